"""Small guarantees behind the CLI: the UR tests cannot skip under CI, no partial study output."""

from __future__ import annotations

import sys

import pytest

from service.commands import study
from tests.support.ur_rtde_required import require_rtde_receive


def test_a_missing_ur_rtde_skips_locally_and_fails_under_ci(monkeypatch):
    monkeypatch.setitem(sys.modules, "rtde_receive", None)  # as if not installed
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception):
        require_rtde_receive()
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true but ur-rtde is not installed"):
        require_rtde_receive()


def test_an_interrupted_study_write_leaves_an_earlier_study_untouched(tmp_path, monkeypatch):
    earlier = tmp_path / "study_runs.csv"
    earlier.write_text("an earlier study\n")

    def interrupted(output_dir, runs):
        raise KeyboardInterrupt  # Ctrl-C while the figures are drawn

    monkeypatch.setattr(study, "_figures", interrupted)
    with pytest.raises(KeyboardInterrupt):
        study._write_outputs(tmp_path, [])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study_runs.csv"]
    assert earlier.read_text() == "an earlier study\n"
