"""Versions that carry the whole kinematic model, on SQLite and PostgreSQL (revision 0012).

A version of any level round-trips through the store whole; its hash covers
every part of the model beyond the offsets, and at level ``offsets`` is the
hash of before. A store written at 0011 reads, once upgraded, as the same
versions with the same hashes (each recomputed here from the hash's text of
format 1, not through the code under test).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import replace
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from alembic import command
from sqlalchemy import JSON, bindparam, text
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from calibration.models.kinematic_model import N_PARAMETERS, KinematicModel
from service.store import migrate, registry
from service.store.identity import model_identity
from service.store.registry import RegistryError, VersionRecord
from service.store.types import UTCDateTime
from tests.service.store.test_registry import CELL, Ticks
from tests.service.store.test_store_schema import GUARDS, _triggers

T0 = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)
SETUP = '[robot]\nmodel = "ur5"\n'
SHA = hashlib.sha256(SETUP.encode()).hexdigest()


def _geometric(seed: int = 0, level: str = "geometric") -> KinematicModel:
    rng = np.random.default_rng(seed)
    covariance = np.diag(rng.uniform(1e-10, 1e-8, N_PARAMETERS))
    covariance[0, 1] = covariance[1, 0] = 2e-11
    covariance[20, 20] = np.nan  # a parameter the prior alone holds, left unknown
    return KinematicModel(
        level=level,  # type: ignore[arg-type]
        offsets=rng.normal(0, 1e-3, 6),
        frame_errors=np.hstack([rng.normal(0, 2e-4, (7, 3)), rng.normal(0, 4e-4, (7, 3))]),
        compliance=rng.uniform(1e-7, 1e-6, 6) if level == "elastic" else np.zeros(6),
        covariance=covariance,
        prior_std=np.r_[np.full(6, 1e-2), np.full(42, 2.5e-4), np.full(6, 1e-5)],
    )


@pytest.fixture
def session(migrated: Engine) -> Iterator[Session]:
    with Session(migrated) as s:
        yield s


def _robot(session: Session) -> registry.RobotRecord:
    record = registry.add_robot(
        session, name="arm", setup_path_or_text=CELL, driver="sim", who="op", clock=Ticks()
    )
    session.commit()
    return record


def _store(session: Session, **given) -> VersionRecord:
    record = registry.add_candidate(
        session,
        "arm",
        observability=None,
        verdict={"ok": True, "reasons": []},
        residuals=None,
        run_id=None,
        software_version="zerocal test",
        who="solver",
        clock=Ticks(),
        **given,
    )
    session.commit()
    return record


def _assert_same_model(got: KinematicModel, expected: KinematicModel) -> None:
    assert got.level == expected.level
    for name in ("offsets", "frame_errors", "compliance", "covariance", "prior_std"):
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)


@pytest.mark.parametrize("level", ["lengths", "geometric", "elastic"])
def test_a_model_version_is_stored_whole_and_read_back_equal(session: Session, level: str):
    robot = _robot(session)
    model = _geometric(1, level)
    stored = _store(session, model=model)
    [_, read] = registry.versions(session, "arm")
    for record in (stored, read):
        _assert_same_model(record.model, model)
        np.testing.assert_array_equal(record.offsets, model.offsets)
        # The offsets' covariance is the model's block, at every level.
        np.testing.assert_array_equal(record.covariance, model.covariance[:6, :6])
        np.testing.assert_array_equal(record.std, np.sqrt(np.diag(model.covariance)[:6]))
        assert record.hash == registry.identity_hash("ur5", robot.setup_sha256, model)
    assert read.hash != registry.identity_hash("ur5", robot.setup_sha256, model.offsets)


def test_an_offsets_model_is_stored_as_offsets_were_with_the_hash_of_before(session: Session):
    robot = _robot(session)
    covariance = np.diag(np.full(6, 1e-8))
    covariance[5, 5] = np.nan
    offsets = np.array([1e-3, -2e-3, 5e-4, 0.0, 0.0, -0.0])
    by_model = _store(session, model=KinematicModel.offsets_only(offsets, covariance))
    by_offsets = _store(session, offsets=offsets, covariance=covariance)
    assert by_model.hash == by_offsets.hash == _hash_format_1("ur5", robot.setup_sha256, offsets)
    for record in registry.versions(session, "arm")[1:]:
        _assert_same_model(record.model, KinematicModel.offsets_only(offsets, covariance))
    assert robot.active.model.level == "offsets" and robot.active.model.covariance is None
    with session.connection() as connection:
        rows = connection.execute(
            text(
                "SELECT level, frame_errors IS NULL, compliance IS NULL, "
                "model_covariance IS NULL, prior_std IS NULL FROM offset_versions"
            )
        ).all()
    assert [tuple(r) for r in rows] == [("offsets", True, True, True, True)] * 3


def test_the_hash_covers_every_part_of_a_model_beyond_the_offsets():
    model = _geometric(2)
    first = registry.identity_hash("ur5", SHA, model)
    assert registry.identity_hash("ur5", SHA, replace(model)) == first
    moved = model.frame_errors.copy()
    moved[3, 4] += 1e-9
    covariance = model.covariance.copy()
    covariance[7, 7] *= 1.001
    changes = {
        "level": {"level": "lengths"},
        "offsets": {"offsets": model.offsets + 1e-9},
        "frame_errors": {"frame_errors": moved},
        "covariance": {"covariance": covariance},
        "no covariance": {"covariance": None},
        "prior_std": {"prior_std": model.prior_std * 2},
    }
    for what, change in changes.items():
        assert registry.identity_hash("ur5", SHA, replace(model, **change)) != first, what
    elastic = _geometric(2, "elastic")
    stiffer = replace(elastic, compliance=elastic.compliance * 0.99)
    assert registry.identity_hash("ur5", SHA, stiffer) != registry.identity_hash(
        "ur5", SHA, elastic
    )
    # Below the rounding (1e-12 m, rad), and -0.0 against 0.0: the same hash.
    assert (
        registry.identity_hash("ur5", SHA, replace(model, offsets=model.offsets + 1e-14)) == first
    )
    zero = KinematicModel(**{**_fields(model), "frame_errors": np.zeros((7, 6))})
    negative_zero = KinematicModel(**{**_fields(model), "frame_errors": -np.zeros((7, 6))})
    assert registry.identity_hash("ur5", SHA, zero) == registry.identity_hash(
        "ur5", SHA, negative_zero
    )


def _fields(model: KinematicModel) -> dict:
    return {
        name: getattr(model, name)
        for name in ("level", "offsets", "frame_errors", "compliance", "covariance", "prior_std")
    }


def test_a_model_version_is_immutable_but_for_its_state(session: Session):
    _robot(session)
    _store(session, model=_geometric(3))
    for column, value in (
        ("frame_errors", "'[]'"),
        ("model_covariance", "NULL"),
        ("prior_std", "NULL"),
        ("compliance", "NULL"),
        ("level", "'elastic'"),
    ):
        with pytest.raises(IntegrityError, match="immutable"), session.begin():
            session.execute(
                text(f"UPDATE offset_versions SET {column} = {value} WHERE version = 1")
            )
        session.rollback()
    with session.begin():
        session.execute(text("UPDATE offset_versions SET state = 'parked' WHERE version = 1"))
    assert registry.versions(session, "arm")[1].state == "parked"


def test_the_database_refuses_a_level_outside_the_names(session: Session):
    _robot(session)
    _store(session, model=_geometric(4))
    with pytest.raises(IntegrityError), session.begin():
        session.execute(
            text(
                "INSERT INTO offset_versions (robot_id, version, state, offsets, software_version,"
                " setup_sha256, identity_sha256, created_at, level) SELECT robot_id, 7,"
                " 'candidate', offsets, software_version, setup_sha256, identity_sha256,"
                " created_at, 'full' FROM offset_versions WHERE version = 1"
            )
        )


def test_add_candidate_takes_a_model_or_offsets_not_both_nor_neither(session: Session):
    _robot(session)
    model = _geometric(5)
    with pytest.raises(RegistryError, match="not both"):
        _store(session, model=model, offsets=np.zeros(6))
    with pytest.raises(RegistryError, match="needs a model"):
        _store(session)
    with pytest.raises(RegistryError, match="must be a KinematicModel"):
        _store(session, model=model.to_json())
    with pytest.raises(RegistryError, match=r"covariance must be 6x6, got \(54, 54\)"):
        _store(session, offsets=np.zeros(6), covariance=model.covariance)
    with pytest.raises(RegistryError, match="covariance at level 'offsets' must be 6x6"):
        _store(session, offsets=np.zeros(6), covariance=np.full((6, 6), np.inf))


# -- a store of revision 0011, upgraded ----------------------------------------------
def _hash_format_1(model: str, setup_sha256: str, offsets) -> str:
    """The identity hash as revision 0011's code wrote it (format 1), spelled out here."""
    counts = " ".join(str(round(v / 1e-12)) for v in offsets)
    canonical = f"zerocal identity 1\nmodel {model}\nsetup {setup_sha256}\noffsets {counts}\n"
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


OLD_VERSIONS = [
    # (number, state, offsets, covariance, verdict)
    (0, "superseded", [0.0] * 6, None, None),
    (
        1,
        "superseded",
        [1.5e-3, -2.25e-3, 0.0, 7.5e-4, -1e-4, 3.125e-4],
        [[1e-8 if i == j else None for j in range(6)] for i in range(6)],
        {"ok": True, "reasons": []},
    ),
    (
        2,
        "active",
        [1.25e-3, -2.5e-3, 1e-5, 7e-4, -1.5e-4, -0.0],
        [[2e-8 if i == j else 1e-10 for j in range(6)] for i in range(6)],
        {"ok": False, "reasons": ["residuals 1.5x the noise model"]},
    ),
]


def _fill_0011(engine: Engine) -> None:
    """Write a robot and its versions with plain SQL, as the code of revision 0011 did."""
    with engine.begin() as connection:
        connection.execute(
            text(
                "INSERT INTO robots (id, name, setup_toml, setup_sha256, driver, thresholds,"
                " created_at) VALUES (1, 'arm', :setup, :sha, 'sim', :thresholds, :at)"
            ).bindparams(
                bindparam("thresholds", type_=JSON()), bindparam("at", type_=UTCDateTime())
            ),
            {"setup": SETUP, "sha": SHA, "thresholds": {}, "at": T0},
        )
        for number, state, offsets, covariance, verdict in OLD_VERSIONS:
            connection.execute(
                text(
                    "INSERT INTO offset_versions (id, robot_id, version, state, offsets,"
                    " covariance, verdict, software_version, setup_sha256, identity_sha256,"
                    " created_at) VALUES (:id, 1, :version, :state, :offsets, :covariance,"
                    " :verdict, 'zerocal 0.1.0', :sha, :hash, :at)"
                ).bindparams(
                    bindparam("offsets", type_=JSON()),
                    bindparam("covariance", type_=JSON(none_as_null=True)),
                    bindparam("verdict", type_=JSON(none_as_null=True)),
                    bindparam("at", type_=UTCDateTime()),
                ),
                {
                    "id": number + 1,
                    "version": number,
                    "state": state,
                    "offsets": offsets,
                    "covariance": covariance,
                    "verdict": verdict,
                    "sha": SHA,
                    "hash": _hash_format_1(model_identity(SETUP), SHA, offsets),
                    "at": T0 + timedelta(minutes=number),
                },
            )


def test_versions_written_at_0011_read_the_same_after_the_upgrade(engine: Engine):
    assert migrate.upgrade(engine, to="0011").after == "0011"
    _fill_0011(engine)
    assert migrate.upgrade(engine) == migrate.Upgrade(before="0011", after=migrate.head())
    with Session(engine) as session:
        records = registry.versions(session, "arm")
        active = registry.active_version(session, "arm")
    assert [r.version for r in records] == [0, 1, 2] and active.version == 2
    for record, (number, state, offsets, covariance, verdict) in zip(
        records, OLD_VERSIONS, strict=True
    ):
        expected_hash = _hash_format_1("ur5", SHA, offsets)
        assert record.hash == expected_hash, number  # as stored, unchanged
        assert registry.identity_hash("ur5", SHA, record.model) == expected_hash  # recomputed
        assert (record.state, record.verdict, record.software_version) == (
            state,
            verdict,
            "zerocal 0.1.0",
        )
        assert record.created_at == T0 + timedelta(minutes=number)
        np.testing.assert_array_equal(record.offsets, offsets)
        expected = None if covariance is None else np.array(covariance, dtype=float)
        if expected is None:
            assert record.covariance is None and record.std is None
        else:
            np.testing.assert_array_equal(record.covariance, expected)  # null read as NaN
        _assert_same_model(record.model, KinematicModel.offsets_only(offsets, expected))
    # The trigger covers the whole model now, and still lets the state change.
    with pytest.raises(IntegrityError, match="immutable"), engine.begin() as connection:
        connection.execute(text("UPDATE offset_versions SET level = 'geometric' WHERE id = 2"))
    assert _triggers(engine) == GUARDS


def test_the_downgrade_to_0011_keeps_the_offsets_and_the_old_guard(engine: Engine):
    migrate.upgrade(engine, to="0011")
    _fill_0011(engine)
    migrate.upgrade(engine)
    with engine.begin() as connection:  # the store has no downgrade command: Alembic's own
        command.downgrade(migrate.alembic_config(connection), "0011")
    with engine.connect() as connection:
        columns = connection.execute(text("SELECT * FROM offset_versions")).keys()
        assert "level" not in columns and "frame_errors" not in columns
        offsets = connection.execute(text("SELECT offsets FROM offset_versions ORDER BY id"))
        assert len(offsets.all()) == len(OLD_VERSIONS)
    with pytest.raises(IntegrityError, match="immutable"), engine.begin() as connection:
        connection.execute(text("UPDATE offset_versions SET offsets = '[]' WHERE id = 2"))
    assert _triggers(engine) == GUARDS
