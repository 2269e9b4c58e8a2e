"""``zerocal robot export --ur-calibration``: a UR controller's calibration.conf, read back.

The round trip a UR arm goes through: zerocal writes the deltas, the
controller adds them to its family's nominal DH table and reports the result
on its primary interface as its kinematics, ``zerocal ur-model`` reads them
into a URDF. Here a loopback server stands in for the controller (as in
tests/service/drivers/test_ur_primary.py): it reports the nominal table plus
the written deltas. The URDF ``ur-model`` writes must then be the stored model
(its frame errors, at ``q_read + offsets``) within the fit the export reported,
and exactly (1e-9 m) when the model's errors are DH deltas. The reported fit
is measured at 2000 configurations within the limits; at 200 others the
largest error may pass the largest of those only by chance, well within the
25 % margin allowed.
"""

from __future__ import annotations

import contextlib
import json
import socket
import struct
import threading
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from sqlalchemy.orm import Session

from calibration.io.export import parse_ur_calibration
from calibration.models.kinematic_model import N_PARAMETERS, KinematicModel
from calibration.models.kinematics import chain_state
from calibration.models.robots import RobotModel, dh_model, from_urdf
from service.cli.main import run
from service.store import registry
from service.store.engine import make_engine
from tests.calibration.io.test_export import HAND_URDF, geometric_model
from tests.service.cli.test_cli_robot import CELL, Cli, strict_json
from tests.service.store.test_registry import Ticks
from tests.support.cells import EXAMPLE as EXAMPLE_CELL
from tests.support.kinematics import dh_frame_errors

MARGIN = 1.25


@pytest.fixture(autouse=True)
def _no_store_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ZEROCAL_DATABASE_URL", raising=False)


@pytest.fixture
def cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Cli:
    """Return the CLI on a new store holding the UR5 ``arm`` (version 0)."""
    tool = Cli(f"sqlite:///{tmp_path / 'store.db'}", capsys)
    added = tool("add", "arm", "--setup", str(CELL), "--driver", "sim", "--who", "tester")
    assert added.code == 0, added.err
    return tool


def _store(cli: Cli, model: KinematicModel, robot: str = "arm") -> int:
    """Store ``model`` as the next version of ``robot``; return its number."""
    engine = make_engine(cli.url)
    try:
        with Session(engine) as session, session.begin():
            return registry.add_candidate(
                session,
                robot,
                model=model,
                observability=None,
                verdict={"ok": True, "reasons": []},
                residuals=None,
                run_id=None,
                software_version="zerocal test",
                who="test",
                clock=Ticks(),
            ).version
    finally:
        engine.dispose()


def _dh_expressible(rng: np.random.Generator) -> KinematicModel:
    """Return a geometric model whose errors are UR5 DH deltas (theta, a, d, alpha)."""
    nominal = dh_model("ur5")
    _, rows = dh_frame_errors(nominal, rng.normal(0, 3e-4, (4, 6)))
    return KinematicModel(
        level="geometric",
        offsets=rng.normal(0, 2e-3, 6),
        frame_errors=rows,
        compliance=np.zeros(6),
        covariance=None,
        prior_std=np.full(N_PARAMETERS, 2.5e-4),
    )


def _controller_reports(conf: Path) -> bytes:
    """Return the primary-interface message a UR5 controller sends with this calibration."""
    deltas = parse_ur_calibration(conf.read_text(encoding="utf-8"), conf)
    table = dh_model("ur5").dh
    assert table is not None
    theta = deltas["delta_theta"]
    a, d = table.a + deltas["delta_a"], table.d + deltas["delta_d"]
    alpha = table.alpha + deltas["delta_alpha"]
    payload = struct.pack(">6I24dI", *range(1, 7), *theta, *a, *d, *alpha, 2)
    package = struct.pack(">iB", 5 + len(payload), 5) + payload
    return struct.pack(">iB", 5 + len(package), 16) + package


def _serve(message: bytes) -> tuple[int, threading.Thread]:
    """Serve ``message`` to one client on loopback, then hold the link until it hangs up."""
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]

    def handle() -> None:
        with listener:
            conn, _ = listener.accept()
            with conn:
                conn.sendall(message)
                with contextlib.suppress(ConnectionResetError):
                    conn.recv(1)

    thread = threading.Thread(target=handle, daemon=True)
    thread.start()
    return port, thread


def _read_back(conf: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> RobotModel:
    """Return the model ``zerocal ur-model`` reads from a controller calibrated with ``conf``."""
    port, thread = _serve(_controller_reports(conf))
    out = tmp_path / "controller.urdf"
    code = run(["ur-model", "127.0.0.1", "--port", str(port), "--family", "ur5", "-o", str(out)])
    thread.join(timeout=5)
    capsys.readouterr()
    assert code == 0
    return from_urdf(out, "tool0")


def _flange_errors(controller: RobotModel, model: KinematicModel) -> tuple[np.ndarray, np.ndarray]:
    """Return the flange position [m] and orientation [rad] errors at 200 readings."""
    nominal = dh_model("ur5")
    rng = np.random.default_rng(99)
    q = rng.uniform(np.maximum(nominal.lower, -np.pi), np.minimum(nominal.upper, np.pi), (200, 6))
    got = chain_state(controller, q).flange2base
    want = chain_state(model.robot_model(nominal), q + model.offsets).flange2base
    relative = np.einsum("nij,nkj->nik", got[:, :3, :3], want[:, :3, :3])
    return (
        np.linalg.norm(got[:, :3, 3] - want[:, :3, 3], axis=1),
        np.array([np.linalg.norm(pin.log3(r)) for r in relative]),
    )


def test_a_geometric_version_round_trips_through_ur_model_within_the_reported_fit(
    cli: Cli, tmp_path: Path
):
    model = geometric_model(np.random.default_rng(21))
    version = _store(cli, model)
    conf, doc_path = tmp_path / "calibration.conf", tmp_path / "arm.json"
    argv = ["export", "arm", "--version", str(version), "--ur-calibration", str(conf)]
    summary = cli(*argv, "--json", str(doc_path)).json()
    assert summary["level"] == "geometric" and summary["written"] == [str(doc_path), str(conf)]
    fit = summary["ur_calibration"]
    assert fit["family"] == "ur5" and 0 < fit["fit_rms_m"] <= fit["fit_max_m"]
    document = json.loads(doc_path.read_text(encoding="utf-8"))
    assert document["ur_calibration"] == fit and document["level"] == "geometric"
    assert document["frame_errors"] == model.frame_errors.tolist()
    position, angle = _flange_errors(_read_back(conf, tmp_path, cli.capsys), model)
    assert np.sqrt(np.mean(position**2)) <= MARGIN * fit["fit_rms_m"]
    assert np.max(position) <= MARGIN * fit["fit_max_m"]
    assert np.max(angle) <= MARGIN * fit["fit_max_rad"]
    # The text output says how well the deltas fit, in mm.
    printed = cli(*argv)
    assert printed.code == 0, printed.err
    assert f"written to {conf}" in printed.out
    assert (
        f"{fit['fit_rms_m'] * 1e3:.3f} mm RMS, {fit['fit_max_m'] * 1e3:.3f} mm max" in printed.out
    )


def test_dh_delta_errors_round_trip_through_ur_model_exactly(cli: Cli, tmp_path: Path):
    model = _dh_expressible(np.random.default_rng(22))
    version = _store(cli, model)
    conf = tmp_path / "calibration.conf"
    ran = cli("export", "arm", "--version", str(version), "--ur-calibration", str(conf))
    assert ran.code == 0, ran.err
    position, angle = _flange_errors(_read_back(conf, tmp_path, cli.capsys), model)
    assert np.max(position) < 1e-9 and np.max(angle) < 1e-9


def test_the_urdf_export_carries_the_frame_errors(cli: Cli, tmp_path: Path):
    model = geometric_model(np.random.default_rng(23))
    version = _store(cli, model)
    urdf = tmp_path / "arm.urdf"
    assert cli("export", "arm", "--version", str(version), "--urdf", str(urdf)).code == 0
    pm = pin.buildModelFromUrdf(str(urdf))
    data, frame = pm.createData(), pm.getFrameId("tool0")
    q = np.random.default_rng(24).uniform(-3, 3, (20, 6))
    want = chain_state(model.robot_model(dh_model("ur5")), q + model.offsets).flange2base
    for row, expected in zip(q, want, strict=True):
        pin.framesForwardKinematics(pm, data, row)
        np.testing.assert_allclose(data.oMf[frame].homogeneous, expected, atol=1e-9)


def test_an_arm_that_is_not_a_ur_is_refused_and_nothing_is_written(cli: Cli, tmp_path: Path):
    (tmp_path / "odd.urdf").write_text(HAND_URDF, encoding="utf-8")
    setup = tmp_path / "odd.toml"
    setup.write_text(
        CELL.read_text(encoding="utf-8").replace(
            'model = "ur5"', f'urdf = "{tmp_path / "odd.urdf"}"\ntip_frame = "tool0"'
        ),
        encoding="utf-8",
    )
    added = cli("add", "odd", "--setup", str(setup), "--driver", "sim", "--who", "tester")
    assert added.code == 0, added.err
    conf, urdf = tmp_path / "calibration.conf", tmp_path / "odd_out.urdf"
    ran = cli("export", "odd", "--urdf", str(urdf), "--ur-calibration", str(conf))
    assert ran.code == 2 and ran.out == ""
    assert "robot 'odd_arm'" in ran.err and "not a UR arm" in ran.err
    assert not conf.exists() and not urdf.exists()  # all or nothing


def test_the_versions_listing_shows_the_level(cli: Cli):
    _store(cli, geometric_model(np.random.default_rng(25)))
    listed = strict_json(cli("versions", "arm", "--json").out)
    assert [v["level"] for v in listed] == ["offsets", "geometric"]
    assert listed[0]["frame_errors"] == [[0.0] * 6] * 7
    text = cli("versions", "arm").out
    assert "level" in text.splitlines()[0] and " geometric " in text


def test_solve_writes_the_ur_calibration_of_its_model_with_the_fit(tmp_path: Path, capsys):
    """``solve --export-ur-calibration``: the conf parses, its fit is printed and in the JSON."""
    samples = tmp_path / "s.csv"
    assert run(["synth", str(EXAMPLE_CELL), "-n", "60", "--seed", "3", "-o", str(samples)]) == 0
    capsys.readouterr()  # the synth's own line
    conf, doc = tmp_path / "calibration.conf", tmp_path / "o.json"
    code = run(
        [
            "solve", str(EXAMPLE_CELL), str(samples), "--q-noise", "1e-6", "--p-noise", "1e-6",
            "--export-ur-calibration", str(conf), "--export-json", str(doc), "--json",
        ]
    )  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert code == 0, out["verdict"]
    deltas = parse_ur_calibration(conf.read_text(encoding="utf-8"), conf)
    assert set(deltas) == {"delta_theta", "delta_a", "delta_d", "delta_alpha"}
    assert out["ur_calibration"]["fit_rms_m"] < 1e-6  # offsets only: exact in DH deltas
    assert json.loads(doc.read_text(encoding="utf-8"))["ur_calibration"] == out["ur_calibration"]
    same = ["solve", str(EXAMPLE_CELL), str(samples), "--export-ur-calibration", str(conf)]
    assert run([*same, "--export-json", str(conf)]) == 2  # one file for two exports
    assert "give each export its own file" in capsys.readouterr().err
