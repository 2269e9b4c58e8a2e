"""``GET /api/v1/metrics``: the fleet's accuracy, runs and alerts in the Prometheus text format.

A custom collector reads the store at each scrape (the store is the truth;
nothing is counted in this process, so a restart or a second process loses
nothing): the status read model (:func:`service.runs.status.robot_status`, the
same the robot's GET shows) and the runs counted by kind and state. Every
robot and every label value is emitted, zeros included, so a dashboard sees
a series appear at 0 rather than from nothing. Base units as Prometheus
names them (metres, seconds).

========================================  =======  =====================================
metric                                    type     labels
========================================  =======  =====================================
zerocal_tcp_error_meters                  gauge    robot (the estimate now)
zerocal_tcp_error_std_meters              gauge    robot
zerocal_tcp_error_upper_bound_meters      gauge    robot (mean + 2 std)
zerocal_tcp_error_threshold_meters        gauge    robot
zerocal_probability_over_threshold        gauge    robot
zerocal_predicted_crossing_seconds        gauge    robot (+Inf: not within the horizon)
zerocal_robot_state                       gauge    robot, state (1 for the current one)
zerocal_active_version                    gauge    robot
zerocal_runs_total                        counter  robot, kind, outcome (the runs made, ended)
zerocal_run_failures_total                counter  robot, kind (runs that ended ``failed``)
zerocal_alerts                            gauge    robot, kind (standing alerts)
========================================  =======  =====================================

A robot never measured has no estimate: its accuracy series are absent.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

from prometheus_client import CollectorRegistry
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from service.api import queries
from service.api.context import ApiContext
from service.runs.status import RobotActivity, RobotStatus, robot_status
from service.store import registry
from service.store.models import AlertKind, RunKind, RunState

ENDED = (RunState.SUCCEEDED, RunState.REJECTED, RunState.ABORTED, RunState.FAILED)


class StoreCollector(Collector):
    """Collects the metrics of every robot in the store at each scrape."""

    def __init__(self, ctx: ApiContext) -> None:
        self.ctx = ctx

    def describe(self) -> Iterator[Metric]:
        """Describe nothing up front: registering must not read the store."""
        return iter(())

    def collect(self) -> Iterator[Metric]:
        """Return the metric families of the store now."""
        ctx = self.ctx
        now = ctx.reads.clock()
        with ctx.reads.sessions() as session:
            names = [r.name for r in registry.robots(session)]
            statuses = [
                robot_status(session, ctx.monitor, n, ctx.config.policy(n), now, cache=ctx.accuracy)
                for n in names
            ]
            counts = queries.run_counts(session)
        yield from _accuracy(statuses)
        yield from _joints(statuses)
        yield from _states(statuses)
        yield from _runs(names, counts)
        yield _alerts(statuses)


def _gauge(name: str, text: str, labels: tuple[str, ...] = ("robot",)) -> GaugeMetricFamily:
    return GaugeMetricFamily(name, text, labels=list(labels))


def _accuracy(statuses: list[RobotStatus]) -> Iterator[Metric]:
    error = _gauge("zerocal_tcp_error_meters", "Estimated TCP error now [m].")
    std = _gauge("zerocal_tcp_error_std_meters", "Its standard deviation [m].")
    bound = _gauge("zerocal_tcp_error_upper_bound_meters", "Estimated TCP error + 2 std [m].")
    threshold = _gauge("zerocal_tcp_error_threshold_meters", "The TCP error tolerated [m].")
    probability = _gauge(
        "zerocal_probability_over_threshold", "Probability the TCP error is over the threshold now."
    )
    crossing = _gauge(
        "zerocal_predicted_crossing_seconds",
        "Seconds to the predicted threshold crossing (+Inf: not within the horizon).",
    )
    for s in statuses:
        a = s.accuracy
        if a is None:
            continue
        error.add_metric([s.name], a.tcp_error_m)
        std.add_metric([s.name], a.tcp_error_std_m)
        bound.add_metric([s.name], a.upper_bound_m)
        threshold.add_metric([s.name], a.threshold_m)
        probability.add_metric([s.name], a.probability_over_threshold)
        seconds = a.seconds_to_crossing
        crossing.add_metric([s.name], math.inf if seconds is None else seconds)
    yield from (error, std, bound, threshold, probability, crossing)


def _joints(statuses: list[RobotStatus]) -> Iterator[Metric]:
    """Each monitored joint's estimated offset error now and its std (joint 1..6)."""
    labels = ("robot", "joint")
    error = _gauge(
        "zerocal_offset_error_radians",
        "A joint's estimated offset error now, true minus active [rad].",
        labels,
    )
    std = _gauge("zerocal_offset_error_std_radians", "Its standard deviation [rad].", labels)
    for s in statuses:
        a = s.accuracy
        if a is None:
            continue
        pairs = zip(a.offset_error_rad, a.offset_error_std_rad, strict=True)
        for j, (mean, sigma) in enumerate(pairs, start=1):
            if mean is not None and sigma is not None:  # not monitored: no sample
                error.add_metric([s.name, str(j)], mean)
                std.add_metric([s.name, str(j)], sigma)
    yield from (error, std)


def _states(statuses: list[RobotStatus]) -> Iterator[Metric]:
    state = _gauge(
        "zerocal_robot_state", "1 for the robot's current state.", labels=("robot", "state")
    )
    version = _gauge("zerocal_active_version", "The robot's active offset version.")
    for s in statuses:
        for value in RobotActivity:
            state.add_metric([s.name, value.value], 1.0 if s.state == value else 0.0)
        version.add_metric([s.name], s.active.version)
    yield from (state, version)


def _runs(names: list[str], counts: dict[tuple[str, str, str], int]) -> Iterator[Metric]:
    runs = CounterMetricFamily(
        "zerocal_runs", "Runs ended, by kind and outcome.", labels=["robot", "kind", "outcome"]
    )
    failures = CounterMetricFamily(
        "zerocal_run_failures", "Runs that ended failed, by kind.", labels=["robot", "kind"]
    )
    for name in names:
        for kind in RunKind:
            for outcome in ENDED:
                found = counts.get((name, kind.value, outcome.value), 0)
                runs.add_metric([name, kind.value, outcome.value], found)
            failed = counts.get((name, kind.value, RunState.FAILED.value), 0)
            failures.add_metric([name, kind.value], failed)
    yield from (runs, failures)


def _alerts(statuses: list[RobotStatus]) -> Metric:
    alerts = _gauge("zerocal_alerts", "Standing alerts, by kind.", labels=("robot", "kind"))
    for s in statuses:
        for kind in AlertKind:
            alerts.add_metric([s.name, kind.value], sum(1 for a in s.alerts if a.kind == kind))
    return alerts


def metrics_registry(ctx: ApiContext) -> CollectorRegistry:
    """Return a registry of the store's metrics alone (not the process's default one)."""
    found = CollectorRegistry(auto_describe=False)
    found.register(StoreCollector(ctx))
    return found
