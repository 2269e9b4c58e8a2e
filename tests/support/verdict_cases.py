"""Hostile files built from the example cell, shared by the verdict tests (API and CLI)."""

from __future__ import annotations

from pathlib import Path

from tests.support.paths import ROOT

EXAMPLES = ROOT / "examples"
CELL_TEXT = (EXAMPLES / "cell.toml").read_text()
SAMPLES = EXAMPLES / "samples.csv"


def hostile_setups(tmp_path: Path) -> dict[str, Path]:
    """Return the example cell with its plate 2 cm away, and with a normal of [0, 0, 1e-8]."""
    moved = CELL_TEXT.replace("point = [0.0, -0.45, 0.10]", "point = [0.0, -0.45, 0.12]")
    flat = CELL_TEXT.replace("normal = [0.0, -0.479, 0.878]", "normal = [0, 0, 1e-8]")
    assert moved != CELL_TEXT and flat != CELL_TEXT
    out = {}
    for name, text in (("moved", moved), ("flat", flat)):
        out[name] = tmp_path / f"{name}.toml"
        out[name].write_text(text)
    return out


def twice(tmp_path: Path) -> Path:
    """Return the example samples written twice into one file (header once)."""
    lines = SAMPLES.read_text().splitlines()
    path = tmp_path / "twice.csv"
    path.write_text("\n".join([lines[0], *lines[1:], *lines[1:]]) + "\n")
    return path
