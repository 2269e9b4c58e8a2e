"""The settings: the service's config file, a robot's operating settings, their defaults.

Owns what an operator writes in ``zerocal.toml`` and ``[robots.NAME]``, checked naming
file and key. Imports ``service.core``, ``monitors`` and ``calibration``; not the store.
"""
