r"""A cell controller's stand-in beside ``zerocal serve``: a shift plan, job starts, a collision.

    .venv/bin/python examples/cell_controller.py --api http://127.0.0.1:8470/api/v1 \
        --token TOKEN --robot cell1 \
        [--opcua opc.tcp://127.0.0.1:4840/zerocal/ --user NAME --password TOKEN] \
        [--jobs 3] [--job-s 120] [--gap-s 60] [--collision-s 10]

``TOKEN`` is a controller token (``zerocal token add cell7 --role controller``);
over OPC UA the user is the token's name and the password the token itself.
It does what a cell controller does over a (shortened) shift, printing each
step on a line:

1. ``PUT /robots/{name}/plan``: a shift from now, ``--jobs`` jobs of
   ``--job-s`` seconds with gaps of ``--gap-s`` before, between and after
   them (the plan format of ARCHITECTURE.md); the service answers with the
   idle windows it will book checks and calibrations into.
2. At each job's planned start it starts the job and reports the start by
   PUTting the plan again with the job's actual start (its end moved by
   the same delay, the later jobs pushed back only where they would
   overlap). There is no job-start endpoint, and a line in a log would
   change nothing: the scheduler books runs only into the gaps of the
   stored plan and stops them before the stored next job, so a job that
   starts late (a longer gap) or runs on must be in the plan to be
   respected. A newer plan replaces the older one from its horizon start
   (the same horizon here), so the PUT is the whole report.
3. ``--collision-s`` seconds into the first job: ``POST /robots/{name}/events``
   with ``{"kind": "collision"}`` (the drift filter is widened, a calibration
   is requested; the service books it into the next gap that holds one).
4. ``GET /robots/{name}/accuracy`` before the collision, after it and at the
   end of the shift: the TCP error with its std, the probability over the
   threshold, the predicted crossing.
5. With ``--opcua``: an asyncua client subscribes to the robot's variables
   under ``Objects/Machines/<robot>`` (EstimatedErrorMm, ErrorUpperBoundMm,
   ProbabilityOverThreshold, SecondsToPredictedCrossing, CalibrationState,
   ActiveVersion) and to its ``CalibrationDueEventType`` events, prints the
   six axes' zero offsets once (``MotionDevices/Manipulator/Axes``, shaped
   after OPC 40010-1), and prints every change until the shift ends.

HTTP goes through the standard library (``urllib``), so nothing beyond
zerocal's own install is needed; asyncua comes with zerocal. Exit status: 0,
or 1 with the service's ``detail`` when a request is refused.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import urllib.error
import urllib.request
from datetime import UTC, datetime, timedelta
from typing import Any

from asyncua import Client, Node, ua

NAMESPACE = "urn:zerocal"
WATCHED = (
    "EstimatedErrorMm",
    "ErrorUpperBoundMm",
    "ProbabilityOverThreshold",
    "SecondsToPredictedCrossing",
    "CalibrationState",
    "ActiveVersion",
)
TIMEOUT_S = 30.0


class Refused(Exception):
    """The service answered a request with an error status (its ``detail`` in the message)."""


def say(line: str) -> None:
    """Print one line of the controller's log, stamped with the UTC time."""
    print(f"{datetime.now(UTC).strftime('%H:%M:%S.%f')[:-3]}Z  {line}", flush=True)


def iso(t: datetime) -> str:
    """Return ``t`` as ISO 8601 UTC with a Z, to the millisecond."""
    return t.astimezone(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class Api:
    """The service's HTTP API at ``base`` (``.../api/v1``) with a bearer token."""

    def __init__(self, base: str, token: str) -> None:
        self.base, self.token = base.rstrip("/"), token

    def call(self, method: str, path: str, body: object | None = None) -> Any:
        """Return the JSON answer of ``method path``; :class:`Refused` for a non-2xx status."""
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(
            f"{self.base}/{path}",
            data=data,
            method=method,
            headers={"Authorization": f"Bearer {self.token}", "Content-Type": "application/json"},
        )
        try:
            with urllib.request.urlopen(request, timeout=TIMEOUT_S) as response:
                return json.loads(response.read() or b"null")
        except urllib.error.HTTPError as error:
            raise Refused(f"{method} {path}: {error.code} {_detail(error)}") from None

    async def __call__(self, method: str, path: str, body: object | None = None) -> Any:
        """Make the call in a thread (urllib blocks; the OPC UA client shares the loop)."""
        return await asyncio.to_thread(self.call, method, path, body)


def _detail(error: urllib.error.HTTPError) -> str:
    text = error.read().decode(errors="replace")
    try:
        return str(json.loads(text).get("detail", text))
    except (ValueError, AttributeError):
        return text


def shift_plan(robot: str, start: datetime, jobs: int, job: timedelta, gap: timedelta) -> dict:
    """Return a plan from ``start``: a gap, then ``jobs`` jobs each followed by a gap."""
    entries = []
    t = start + gap
    for k in range(jobs):
        entries.append({"id": f"J{k + 1}", "start": iso(t), "end": iso(t + job)})
        t += job + gap
    return {"robot": robot, "horizon": {"start": iso(start), "end": iso(t)}, "jobs": entries}


def started(plan: dict, job_id: str, at: datetime) -> dict:
    """Return ``plan`` with job ``job_id`` started at ``at``, its end moved by as much.

    A later job that would then overlap is pushed back just enough; the
    horizon's end grows if the last job needs it.
    """
    jobs = [dict(job) for job in plan["jobs"]]
    index = next(k for k, job in enumerate(jobs) if job["id"] == job_id)
    shift = at - _time(jobs[index]["start"])
    edge = None
    for job in jobs[index:]:
        start, end = _time(job["start"]), _time(job["end"])
        moved = start + shift if job["id"] == job_id else max(start, edge or start)
        job["start"], job["end"] = iso(moved), iso(moved + (end - start))
        edge = _time(job["end"])
    horizon_end = max(_time(plan["horizon"]["end"]), edge or at)
    horizon = {"start": plan["horizon"]["start"], "end": iso(horizon_end)}
    return {"robot": plan["robot"], "horizon": horizon, "jobs": jobs}


def _time(text: str) -> datetime:
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


def accuracy_line(reply: dict) -> str:
    """Return the accuracy answer as a line (mm, %, the crossing)."""
    estimate = reply.get("estimate")
    if estimate is None:
        return "accuracy: no estimate yet (before the robot's first check or calibration)"
    crossing = estimate.get("predicted_crossing") or "none within the horizon"
    return (
        f"accuracy: {estimate['tcp_error_m'] * 1e3:.3f} mm +- "
        f"{estimate['tcp_error_std_m'] * 1e3:.3f} mm, upper bound "
        f"{estimate['upper_bound_m'] * 1e3:.3f} mm, P(over {estimate['threshold_m'] * 1e3:g} mm) "
        f"{100 * estimate['probability_over_threshold']:.1f} %, predicted crossing {crossing}"
    )


async def run_shift(api: Api, robot: str, args: argparse.Namespace) -> None:
    """Send the plan, start its jobs on time, report a collision, read the accuracy."""
    start = datetime.now(UTC).replace(microsecond=0) + timedelta(seconds=1)
    plan = shift_plan(
        robot, start, args.jobs, timedelta(seconds=args.job_s), timedelta(seconds=args.gap_s)
    )
    stored = await api("PUT", f"robots/{robot}/plan", plan)
    windows = ", ".join(f"{w['start']} to {w['end']}" for w in stored.get("windows", []))
    say(f"plan {stored.get('plan_id')} stored: {len(plan['jobs'])} jobs; idle windows {windows}")
    say(accuracy_line(await api("GET", f"robots/{robot}/accuracy")))
    for k, job in enumerate(list(plan["jobs"])):
        job = next(j for j in plan["jobs"] if j["id"] == job["id"])  # as last re-sent
        await _until(_time(job["start"]))
        at = datetime.now(UTC)
        plan = started(plan, job["id"], at)
        await api("PUT", f"robots/{robot}/plan", plan)
        say(f"job {job['id']} started at {iso(at)} (planned {job['start']}): plan re-sent")
        if k == 0:
            await _until(at + timedelta(seconds=args.collision_s))
            outcome = await api("POST", f"robots/{robot}/events", {"kind": "collision"})
            say(
                f"collision reported (event {outcome.get('event_id')}): requests "
                f"{outcome.get('request')} (run {outcome.get('request_run_id')})"
            )
            say(accuracy_line(await api("GET", f"robots/{robot}/accuracy")))
    await _until(_time(plan["horizon"]["end"]))
    say(accuracy_line(await api("GET", f"robots/{robot}/accuracy")))
    say("shift over")


async def _until(t: datetime) -> None:
    await asyncio.sleep(max((t - datetime.now(UTC)).total_seconds(), 0.0))


def shown(name: str, value: Any) -> str:
    """Return a variable's value as the controller's display shows it (mm to the micrometre)."""
    if value is None:
        return "none yet"
    if name.endswith("Mm"):
        return f"{value:.3f} mm"
    if name == "ProbabilityOverThreshold":
        return f"{100 * value:.1f} %"
    if name == "SecondsToPredictedCrossing":
        return "none within the horizon" if value < 0 else f"{value:.0f} s"
    return str(value)


class Changes:
    """asyncua's subscription handler: prints a variable when its shown value changes, and events.

    The server refreshes the accuracy every second (the estimate's std grows
    with the time since the last check), so the raw values change at every
    refresh; a display shows them to the micrometre.
    """

    def __init__(self, robot: str, names: dict[Node, str]) -> None:
        self.robot, self.names = robot, names
        self.last: dict[str, str] = {}

    def datachange_notification(self, node: Node, value: Any, data: Any) -> None:
        """Print the variable's new value if it shows differently."""
        name = self.names.get(node, str(node))
        text = shown(name, value)
        if self.last.get(name) != text:
            self.last[name] = text
            say(f"opcua {self.robot}.{name} = {text}")

    def event_notification(self, event: Any) -> None:
        """Print a CalibrationDue event: its message and the window it names, if any."""
        message = getattr(event, "Message", None)
        text = message.Text if isinstance(message, ua.LocalizedText) else message
        window = getattr(event, "WindowStart", None)
        if isinstance(window, datetime) and window.tzinfo is None:
            window = window.replace(tzinfo=UTC)  # OPC UA's DateTime is UTC
        at = f" (window from {iso(window)})" if isinstance(window, datetime) else ""
        say(f"opcua event CalibrationDue on {self.robot}: {text}{at}")


async def watch_opcua(args: argparse.Namespace, stop: asyncio.Event) -> None:
    """Subscribe to the robot's variables and its CalibrationDue events until ``stop``."""
    client = Client(args.opcua, timeout=TIMEOUT_S)
    client.session_timeout = 600_000  # [ms]: asyncua's server grants at most 10 min
    if args.user:
        client.set_user(args.user)
        client.set_password(args.password or "")
    async with client:
        ns = await client.get_namespace_index(NAMESPACE)
        robot = await client.nodes.objects.get_child([f"{ns}:Machines", f"{ns}:{args.robot}"])
        nodes = {await robot.get_child(f"{ns}:{name}"): name for name in WATCHED}
        subscription = await client.create_subscription(500, Changes(args.robot, nodes))
        await subscription.subscribe_data_change(list(nodes))
        due = await client.nodes.base_event_type.get_child(f"{ns}:CalibrationDueEventType")
        await subscription.subscribe_events(robot, due)
        say(f"opcua: subscribed to {', '.join(WATCHED)} and CalibrationDue of {args.robot}")
        say(f"opcua {args.robot} axis zero offsets [mrad]: {await _zero_offsets(robot, ns)}")
        await stop.wait()
        await subscription.delete()


async def _zero_offsets(robot: Node, ns: int) -> str:
    """Return the six axes' zero offsets (MotionDevices/Manipulator/Axes, OPC 40010-1's shape)."""
    axes = await robot.get_child([f"{ns}:MotionDevices", f"{ns}:Manipulator", f"{ns}:Axes"])
    shown = []
    for j in range(1, 7):
        offset = await axes.get_child(
            [f"{ns}:Axis{j}", f"{ns}:ParameterSet", f"{ns}:ZeroOffsetRad"]
        )
        shown.append(f"{1e3 * await offset.read_value():+.3f}")
    return " ".join(shown)


async def run(args: argparse.Namespace) -> None:
    """Run the shift, with the OPC UA watcher beside it when asked for."""
    api = Api(args.api, args.token)
    if not args.opcua:
        await run_shift(api, args.robot, args)
        return
    stop = asyncio.Event()
    watcher = asyncio.create_task(watch_opcua(args, stop))
    try:
        await asyncio.sleep(1.0)  # the first values arrive before the plan: a baseline
        if watcher.done():
            watcher.result()  # raises what stopped it (the server's refusal, a wrong name)
        await run_shift(api, args.robot, args)
    finally:
        stop.set()
        await watcher


def parser() -> argparse.ArgumentParser:
    """Return the example's argument parser."""
    parse = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parse.add_argument("--api", required=True, help="the API's base URL, ending in /api/v1")
    parse.add_argument("--token", required=True, help="a controller token")
    parse.add_argument("--robot", required=True, help="the robot's name in the store")
    parse.add_argument("--opcua", help="the OPC UA endpoint (opc.tcp://...); none: HTTP only")
    parse.add_argument("--user", help="OPC UA user: the token's name (none: anonymous)")
    parse.add_argument("--password", help="OPC UA password: the token")
    parse.add_argument("--jobs", type=int, default=3, help="jobs in the shift")
    parse.add_argument("--job-s", type=float, default=120.0, help="each job's length [s]")
    parse.add_argument("--gap-s", type=float, default=60.0, help="the gaps around them [s]")
    parse.add_argument(
        "--collision-s", type=float, default=10.0, help="the collision, into the first job [s]"
    )
    return parse


def main(argv: list[str] | None = None) -> int:
    """Run the example; return its exit status."""
    args = parser().parse_args(argv)
    if args.jobs < 1 or args.job_s <= 0 or args.gap_s <= 0 or args.collision_s < 0:
        parser().error("--jobs must be >= 1, --job-s and --gap-s > 0, --collision-s >= 0")
    if args.collision_s >= args.job_s:
        parser().error("--collision-s must fall inside the first job (less than --job-s)")
    try:
        asyncio.run(run(args))
    except Refused as refused:
        say(f"refused: {refused}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
