"""What a run of a shot leaves behind for the report: true states, applied inputs and solver figures per tick.

The record of one drone's turn is :class:`protocol.runtime.TraceMsg`, defined once: the drone's
closed-loop step (:mod:`agent.step`) makes it, the distributed run publishes and records it as it
is, and :func:`shot_log` is the one builder of the report's :class:`ShotLog` from such records, in
the in-process simulator, the distributed demo and a replayed recording alike. Plain data: no
planner, no CasADi.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.messages import PlanMsg
from protocol.runtime import RoundMsg, TraceMsg
from vehicle import model

IDEAL_PLANT = {"name": "ideal", "noise": 0.0, "latency_ms": 0.0}
"""``metrics.json``'s ``plant`` of a run flown by the planner's own twin, unless told otherwise."""


@dataclass
class FramingSetpoint:
    """One framed subject as the planner was asked to frame it during a tick."""

    subject: str
    screen: tuple[float, float]
    distance_m: float
    weight: float


def shot_framing(drone: Any) -> tuple[FramingSetpoint, ...]:
    """A shot drone's framing goals as setpoints (what it frames before any command changes them)."""
    return tuple(FramingSetpoint(f.subject, tuple(f.screen), f.distance, f.weight) for f in drone.framing)


def wire_framing(rows: Iterable[Sequence[Any]]) -> tuple[FramingSetpoint, ...]:
    """Setpoints from their wire form, ``[subject, screen_x, screen_y, distance_m, weight]`` each (``TraceMsg.framing``)."""
    return tuple(FramingSetpoint(s, (sx, sy), dist, w) for s, sx, sy, dist, w in rows)


@dataclass
class DroneTrace:
    """One drone over a shot of T ticks. Sample i of ``states`` is the true state at time i*dt."""

    name: str
    radius_m: float
    states: list[np.ndarray] = field(default_factory=list)        # T+1 true states (NX,), index 0 = start
    inputs: list[np.ndarray] = field(default_factory=list)        # T inputs (NU,) applied during tick i
    slack_max: list[float] = field(default_factory=list)          # T: largest collision slack of the plan of tick i
    solve_ms: list[float] = field(default_factory=list)           # T: wall time of the solve of tick i
    status: list[str] = field(default_factory=list)               # T: "ok" | "fallback-shift" | "fallback-hover"
    framing: list[list[FramingSetpoint]] = field(default_factory=list)  # T: setpoints in force during tick i
    rail_index: list[int] = field(default_factory=list)           # T: index into ``rails`` of the rail in force at tick i
    rails: list[list[tuple[float, float, float]]] = field(default_factory=list)  # every rail this drone flew, in order
    plans: list[np.ndarray] = field(default_factory=list)         # T planned positions (N+1, 3) of tick i
    cost: list[float] = field(default_factory=list)               # T: stage cost of the true state and applied input
    commanded: list[np.ndarray] = field(default_factory=list)     # T: the first input as planned, before clipping
    qp_converged: list[bool] = field(default_factory=list)        # T: HPIPM returned success: in its speed_abs mode
    # that is the complementarity gap under the tolerance (the residuals are not computed; a failed landing's QP counts)
    rails_closed: list[bool] = field(default_factory=list)        # per entry of ``rails``: a loop (default open)
    age_ms: list[float] = field(default_factory=list)             # T: age of the measured state tick i planned from
    margin_m: list[float] = field(default_factory=list)           # T: collision margin of the plan of tick i
    horizon_margin_m: list[float] = field(default_factory=list)   # T: ... at its last stage (actors, obstacles)
    out_of_bounds: list[bool] = field(default_factory=list)       # T: the solver proposed an input beyond the limits
    plan_end: list[np.ndarray | None] = field(default_factory=list)  # T: the last state (NX,) of the plan of tick i

    def start(self, x0: Any, rail: Iterable[Sequence[float]], closed: bool) -> None:
        """The first sample: the state at time 0 and the rail the shot gives the drone."""
        self.states.append(np.asarray(x0, dtype=float))
        self.add_rail(rail, closed)

    def add_rail(self, rail: Iterable[Sequence[float]], closed: bool) -> None:
        """A rail the drone flies from the next tick on."""
        self.rails.append([(float(p[0]), float(p[1]), float(p[2])) for p in rail])
        self.rails_closed.append(bool(closed))

    def add(self, rec: TraceMsg, *, rail_changed: bool, x_next: Any, plan: np.ndarray | None = None) -> None:
        """One tick: `rec` as flown, `x_next` the true state after it (sample ``tick + 1``).

        `rail_changed`: the rail in `rec` replaced the one before; `plan`: the planned positions
        (default the previous tick's).
        """
        if rail_changed:
            self.add_rail(rec.rail, rec.rail_closed)
        self.inputs.append(np.asarray(rec.u, dtype=float))
        self.commanded.append(np.asarray(rec.u if rec.u_commanded is None else rec.u_commanded, dtype=float))
        self.qp_converged.append(bool(rec.qp_converged))
        self.out_of_bounds.append(bool(rec.out_of_bounds))
        self.slack_max.append(float(rec.slack_max))
        self.solve_ms.append(float(rec.solve_ms))
        self.status.append(rec.status)
        self.framing.append(list(wire_framing(rec.framing)))
        self.rail_index.append(len(self.rails) - 1)
        self.plans.append(plan if plan is not None else self.plans[-1])
        self.cost.append(float(rec.cost))
        self.age_ms.append(float(rec.age_ms))
        self.margin_m.append(float(rec.margin_m))
        self.horizon_margin_m.append(float(rec.horizon_margin_m))
        self.plan_end.append(None if rec.plan_end is None else np.asarray(rec.plan_end, dtype=float))
        self.states.append(np.asarray(x_next, dtype=float))

    def rail_closed(self, k: int) -> bool:
        """Whether rail ``k`` of ``rails`` is a closed loop."""
        return bool(self.rails_closed[k]) if 0 <= k < len(self.rails_closed) else False


@dataclass
class ShotLog:
    """A whole shot: times, true subject positions, every drone's trace, and round timing."""

    shot_name: str
    dt_s: float
    times: list[float] = field(default_factory=list)              # T+1 sample times
    subjects: dict[str, list[np.ndarray]] = field(default_factory=dict)  # name -> T+1 true positions (3,)
    drones: list[DroneTrace] = field(default_factory=list)
    round_ms: list[float] = field(default_factory=list)           # T: wall time of each planning round
    missed_deadlines: int = 0
    solver_failures: int = 0
    plant: dict = field(default_factory=lambda: dict(IDEAL_PLANT))  # metrics.json "plant"

    @property
    def ticks(self) -> int:
        return len(self.round_ms)

    def drone(self, name: str) -> DroneTrace:
        for d in self.drones:
            if d.name == name:
                return d
        raise KeyError(name)


def framing_rows(setpoints: Iterable[FramingSetpoint]) -> list[tuple[str, float, float, float, float]]:
    """Setpoints in their wire form (``TraceMsg.framing``): ``[subject, screen_x, screen_y, distance_m, weight]``."""
    return [(f.subject, float(f.screen[0]), float(f.screen[1]), float(f.distance_m), float(f.weight))
            for f in setpoints]


def _skipped(drone: str, tick: int, trace: DroneTrace, framing: Sequence[FramingSetpoint]) -> TraceMsg:
    """The record of a tick a drone did not plan in: no input, the setpoints and the rail it had, its state held."""
    x = [float(v) for v in trace.states[-1]]
    zero = [0.0] * model.NU
    return TraceMsg(drone=drone, tick=tick, t=0.0, x_meas=x, x_true=x, x_next=x, u=zero, u_commanded=zero,
                    status="skipped", slack_max=0.0, solve_ms=math.nan, plan_ms=math.nan, cost=0.0,
                    framing=framing_rows(framing), rail_version=-1, rail=[(p[0], p[1], p[2]) for p in trace.rails[-1]],
                    rail_closed=trace.rail_closed(len(trace.rails) - 1), age_ms=math.nan, margin_m=math.nan,
                    horizon_margin_m=math.nan)


def shot_log(shot: Any, ticks: int, traces: Mapping[tuple[str, int], TraceMsg], *,
             plans: Mapping[tuple[str, int], np.ndarray] | None = None, round_ms: Sequence[float] = (),
             missed_deadlines: int = 0, starts: Mapping[str, Any] | None = None, plant: dict | None = None) -> ShotLog:
    """The report's log of ticks ``0..ticks-1`` of `shot`, from its turn records: the one builder for the sim, the
    demo and a replay.

    `traces`: (drone, tick) -> its record; `plans`: (drone, tick) -> the planned positions (N+1, 3) (a tick
    without one shows the previous tick's); `round_ms`: the rounds' wall times (NaN where unknown); `starts`:
    drone -> its true state at time 0 (default: hovering at the shot's start); `plant`: ``metrics.json``'s
    ``plant`` (default the ideal twin). A drone with no record of a tick did not plan in it: it holds its
    state and flies hover there. A record's rail replaces the one before when its ``rail_version`` changes
    within one agent process (``incarnation``), or when a restarted agent flies a different rail. Its true
    state after the tick is ``x_next``, else (a real drone) the next record's ``x_true``, else what it
    measured. Solver failures are the records' ``solve_failed``.
    """
    plans = plans or {}
    starts = starts or {}
    dt = float(shot.dt)
    lg = ShotLog(shot.name, dt)
    if plant is not None:
        lg.plant = dict(plant)
    lg.times = [0.0] + [(i + 1) * dt for i in range(ticks)]
    for s in shot.subjects:
        lg.subjects[s.name] = [np.array(s.position(0.0))] + [np.array(s.position((i + 1) * dt)) for i in range(ticks)]
    failures = 0
    for d in shot.drones:
        tr = DroneTrace(d.name, d.radius)
        x0 = starts.get(d.name)
        tr.start(model.hover_state(d.start, d.yaw, d.gimbal_tilt) if x0 is None else x0, d.rail, d.closed)
        framing = shot_framing(d)
        rail_key: tuple[str, int] | None = None
        plan = np.tile(tr.states[0][:3], (shot.horizon + 1, 1))
        for i in range(ticks):
            tm = traces.get((d.name, i))
            if tm is None:
                tr.add(_skipped(d.name, i, tr, framing), rail_changed=False, x_next=tr.states[-1], plan=plan)
                continue
            key = (tm.incarnation, tm.rail_version)
            rail = [tuple(map(float, p)) for p in tm.rail]
            if rail_key is None:
                changed = tm.rail_version != 0 or rail != tr.rails[-1]
            else:
                changed = key != rail_key and (key[0] == rail_key[0] or rail != tr.rails[-1])
            rail_key = key
            framing = wire_framing(tm.framing)
            failures += tm.solve_failed
            plan = plans.get((d.name, i), plan)
            x_next = tm.x_next
            if x_next is None:
                nxt = traces.get((d.name, i + 1))
                x_next = nxt.x_true if nxt is not None and nxt.x_true is not None else (tm.x_true or tm.x_meas)
            tr.add(tm, rail_changed=changed, x_next=x_next, plan=plan)
        lg.drones.append(tr)
    lg.round_ms = [float(r) for r in round_ms] + [math.nan] * max(0, ticks - len(round_ms))
    lg.missed_deadlines = int(missed_deadlines)
    lg.solver_failures = int(failures)
    return lg


class RunRecords:
    """What a distributed run publishes that its report needs, keyed as :func:`shot_log` takes it: every turn's
    record, every plan's positions and the coordinator's rounds. Filled live (the demo's collector) or from a
    recording (``skyrail report``)."""

    def __init__(self) -> None:
        self.traces: dict[tuple[str, int], TraceMsg] = {}
        self.plans: dict[tuple[str, int], np.ndarray] = {}
        self.rounds: dict[int, RoundMsg] = {}

    def add(self, msg: TraceMsg | PlanMsg | RoundMsg) -> None:
        """One decoded message (the newest of a drone's tick, or of a round, replaces an older one)."""
        if isinstance(msg, TraceMsg):
            self.traces[(msg.drone, int(msg.tick))] = msg
        elif isinstance(msg, PlanMsg):
            self.plans[(msg.drone, int(msg.tick))] = msg.states_array()[:, 0:3].copy()
        elif isinstance(msg, RoundMsg):
            self.rounds[int(msg.tick)] = msg

    @property
    def missed_deadlines(self) -> int:
        """The run's missed deadlines (each round carries the total so far)."""
        return max((int(r.missed_deadlines) for r in self.rounds.values()), default=0)

    def shot_log(self, shot: Any, ticks: int, *, plant: dict | None = None) -> ShotLog:
        """The report's log of ticks ``0..ticks-1`` (a round not recorded: NaN)."""
        return shot_log(shot, ticks, self.traces, plans=self.plans,
                        round_ms=[float(self.rounds[i].round_ms) if i in self.rounds else math.nan
                                  for i in range(ticks)],
                        missed_deadlines=self.missed_deadlines, plant=plant)


class TurnTally:
    """A long run's turns counted, not kept: for each tick of ``ticks``, which drones of ``names`` its round says
    took their turn (planned or failed) and whose turn record arrived, in arrays sized once at the start, so that an
    hour of flying holds the memory of its first minute (a run's report is then made from its recording). Records of
    another drone or of a tick outside the shot are counted apart (``strays``), never kept."""

    def __init__(self, names: Sequence[str], ticks: int) -> None:
        self.index = {str(n): i for i, n in enumerate(names)}
        self.names = list(self.index)
        self.ticks = int(ticks)
        self.expected = np.zeros((self.ticks, len(self.names)), dtype=bool)   # the round's planned and failed
        self.seen = np.zeros_like(self.expected)                              # a turn record arrived
        self.round_seen = np.zeros(self.ticks, dtype=bool)
        self.rounds = 0             # distinct ticks with a round
        self.traces = 0             # distinct (drone, tick) turn records
        self.missed_deadlines = 0   # the newest round's total (each round carries the total so far)
        self.strays = 0

    def add(self, msg: TraceMsg | PlanMsg | RoundMsg) -> None:
        if isinstance(msg, TraceMsg):
            i, tick = self.index.get(msg.drone), int(msg.tick)
            if i is None or not 0 <= tick < self.ticks:
                self.strays += 1
            elif not self.seen[tick, i]:
                self.seen[tick, i] = True
                self.traces += 1
        elif isinstance(msg, RoundMsg):
            tick = int(msg.tick)
            if not 0 <= tick < self.ticks:
                self.strays += 1
                return
            self.missed_deadlines = max(self.missed_deadlines, int(msg.missed_deadlines))
            if not self.round_seen[tick]:
                self.round_seen[tick] = True
                self.rounds += 1
            row = self.expected[tick]
            row[:] = False
            for name in (*msg.planned, *msg.failed):
                i = self.index.get(name)
                if i is not None:
                    row[i] = True

    def has_round(self, tick: int) -> bool:
        return 0 <= int(tick) < self.ticks and bool(self.round_seen[int(tick)])

    def missing(self, ticks: int | None = None) -> list[tuple[str, int]]:
        """(drone, tick) of every turn a round of ticks ``0..ticks-1`` says was taken whose record never came."""
        n = self.ticks if ticks is None else max(0, min(int(ticks), self.ticks))
        gone = self.expected[:n] & ~self.seen[:n]
        return [(self.names[int(i)], int(t)) for t, i in zip(*np.nonzero(gone))]
