"""The zerocal daemon and its command line: config, store, scheduler, API, CLI."""
