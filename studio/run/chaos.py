"""``skyrail chaos SHOT --seed S --faults N``: a seeded schedule of faults while the studio flies a shot in real time.

The studio's real processes (router, scene, coordinator, one agent per drone, a recorder) fly
SHOT looped (as ``skyrail soak`` loops it) on emulated Bebop 2s: each drone is a
:class:`~bebop_bridge.emulator.BebopEmulator` in this process, its agent on ``bebop://`` to it,
so a drone outlives its agent and its true state is read from the emulator itself. As in a
studio, motion capture sees the drones too (a Bebop reports no position of its own): this
process publishes each drone's position every 50 ms on ``mocap/<drone>``. Faults fire
at their times from a seeded schedule, and what was broken is mended after the fault's outage:

======================  ===================================================  ======================
kind                    fault                                                mended by
======================  ===================================================  ======================
``agent-kill``          SIGKILL one drone's agent                            starting it again
``coordinator-stop``    SIGSTOP the coordinator                              SIGCONT
``router-restart``      SIGKILL the router                                   starting it again
``recorder-kill``       SIGKILL the recorder                                 a new one, next file
``link-cut``            one drone's radio link cut (every datagram lost)     restoring it
``mocap-stop``          SIGKILL the scene, and the drones' capture stops     starting it again
======================  ===================================================  ======================

A few operator commands (framing edits, and one the agent must refuse) go to the agents during
the run. Then the invariants are checked on the true states (:func:`check_invariants`): no
collision (two drones closer than their radii, a drone inside an actor's or an obstacle's
ellipsoid); every drone at every moment (sampled every 50 ms) either flying its plan (within
:data:`PLAN_TOL_M` of where its newest plan put it for now; level when no plan is in force) or
landed, and from a fault's failsafe time on (:data:`FAILSAFE_S`) until it plans again hovering
(level, its speed not rising: a Bebop's hover levels it and drag slows it) or landed; every operator command
answered, applied or refused (one sent while its agent or the router is known to be down may
go unanswered: the tool says so); every recording file readable, the last one to within
:data:`RECORDING_LOSS_S` of the run's end and a killed one to within that of its kill.

JSON::

    {"seed", "minutes", "drones", "faults": [{"t", "kind", "target", "outage_s", "mended_t", "resumed_t"}],
     "collisions", "invariant_violations": [{"t", "kind", "drone", "what"}], "recording_readable",
     "recording": [...], "commands": [...], "min_drone_separation_m", "judged", "turns", "missed_deadlines", "wall_s"}

:func:`chaos_schedule` and :func:`check_invariants` are pure; :func:`main` is the shell.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import random
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from studio.measure.metrics import ellipsoid_clearance

log = logging.getLogger(__name__)

__all__ = ["FAILSAFE_S", "KINDS", "PLAN_TOL_M", "RECORDING_LOSS_S", "ChaosRun", "Command", "Fault", "Segment",
           "Track", "check_invariants", "chaos_schedule", "main", "max_faults"]

# --------------------------------------------------------------------------- the schedule (pure)
KINDS = ("agent-kill", "coordinator-stop", "router-restart", "recorder-kill", "link-cut", "mocap-stop")

OUTAGE_S: dict[str, tuple[float, float]] = {
    "agent-kill": (0.5, 2.0),        # dead this long before it is started again
    "coordinator-stop": (1.0, 3.0),  # stopped this long (under the 10 s Zenoh lease: it is not seen gone)
    "router-restart": (0.5, 2.0),
    "recorder-kill": (0.5, 1.5),
    "link-cut": (1.0, 4.0),          # under the bridge's 5 s link-loss timeout, and over it with a slow restore
    "mocap-stop": (1.5, 4.0),        # over the agents' 1 s of stale motion capture
}
"""How long each kind of fault lasts before it is mended (drawn uniformly in the range)."""

RECOVERY_S: dict[str, float] = {
    "agent-kill": 10.0,      # a new agent process: Python, CasADi, its solver, its link's handshake
    "coordinator-stop": 4.0,
    "router-restart": 6.0,   # every client reconnects on its own
    "recorder-kill": 3.0,
    "link-cut": 5.0,
    "mocap-stop": 8.0,       # a new scene process
}
"""Time after a fault is mended before the next one may start: the system recovers in between."""

LEAD_S = 10.0   # no fault before: every drone flying its plan
TAIL_S = 8.0    # nor this close to the end: the last fault's recovery is seen

SETTLE_S = 1.0   # a level attitude from full tilt (the Bebop's roll and pitch lags are 0.2-0.3 s)
LOAD_SLACK_S = 0.5   # a busy machine's share: processes on two cores run late
FAILSAFE_S: dict[str, float] = {
    "agent-kill": 0.3 + SETTLE_S + LOAD_SLACK_S,         # the drone's own: PCMD held 0.3 s, then hover
    "coordinator-stop": 0.2 + SETTLE_S + LOAD_SLACK_S,   # the agents' watchdog: no token or tick for 0.2 s
    "router-restart": 0.2 + SETTLE_S + LOAD_SLACK_S,
    "recorder-kill": math.inf,                          # no drone depends on it
    "link-cut": 0.3 + SETTLE_S + LOAD_SLACK_S,          # the drone's own, as for a dead agent
    "mocap-stop": 1.0 + 0.1 + SETTLE_S + LOAD_SLACK_S,  # the agents' 1 s of stale motion capture (shot time)
}
"""From a fault's start, the time by which every drone it affects hovers or has landed (until it plans again)."""


@dataclass(frozen=True)
class Fault:
    """One scheduled fault: at `t` s of the run, `kind` of :data:`KINDS` on `target`, mended `outage_s` later."""

    t: float
    kind: str
    target: str
    outage_s: float

    @property
    def mend_t(self) -> float:
        return self.t + self.outage_s


def _need_s(kind: str) -> float:
    return OUTAGE_S[kind][1] + RECOVERY_S[kind]


def max_faults(duration_s: float) -> int:
    """The most faults a run of `duration_s` holds with every kind's outage and recovery in its slot."""
    usable = duration_s - LEAD_S - TAIL_S
    return max(0, int(usable // max(_need_s(k) for k in KINDS)))


def chaos_schedule(seed: int, faults: int, duration_s: float, drones: Sequence[str],
                   kinds: Sequence[str] = KINDS) -> list[Fault]:
    """`faults` faults over a run of `duration_s`, drawn from `seed` alone (the same seed: the same schedule).

    The run between :data:`LEAD_S` and ``duration_s - TAIL_S`` is cut into equal slots, one fault
    each, placed at a drawn time in its slot so that its longest outage and its recovery
    (:data:`RECOVERY_S`) end within the slot. Kinds come in rounds, each a drawn order of
    `kinds`, so every kind appears once `faults` >= ``len(kinds)``; a drone's fault falls on a
    drawn drone. ValueError when the slots are too short for the faults (say how many fit).
    """
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"--seed: an integer, got {seed!r}")
    if isinstance(faults, bool) or not isinstance(faults, int) or faults < 1:
        raise ValueError(f"--faults: at least 1, got {faults!r}")
    if not drones:
        raise ValueError("a chaos run needs at least one drone")
    unknown = [k for k in kinds if k not in KINDS]
    if not kinds or unknown:
        raise ValueError(f"kinds: from {', '.join(KINDS)}, got {list(kinds)!r}")
    usable = duration_s - LEAD_S - TAIL_S
    slot = usable / faults
    need = max(_need_s(k) for k in kinds)
    if not (math.isfinite(slot) and slot >= need):
        fit = max(0, int(usable // need)) if math.isfinite(usable) else 0
        raise ValueError(f"--faults {faults}: at most {fit} fit in {duration_s:g} s (each fault's slot needs "
                         f"{need:g} s: its outage and the recovery after it; the first {LEAD_S:g} s and the last "
                         f"{TAIL_S:g} s are fault-free)")
    rng = random.Random(int(seed))
    order: list[str] = []
    while len(order) < faults:
        block = list(kinds)
        rng.shuffle(block)
        if order and len(block) > 1 and block[0] == order[-1]:   # no kind twice in a row across rounds
            block[0], block[-1] = block[-1], block[0]
        order += block
    out = []
    for i, kind in enumerate(order[:faults]):
        lo, hi = OUTAGE_S[kind]
        outage = round(rng.uniform(lo, hi), 2)
        t = LEAD_S + i * slot + rng.uniform(0.0, slot - _need_s(kind))
        target = {"agent-kill": None, "link-cut": None, "coordinator-stop": "coordinator", "router-restart": "router",
                  "recorder-kill": "recorder", "mocap-stop": "scene"}[kind] or rng.choice(list(drones))
        out.append(Fault(round(t, 2), kind, target, outage))
    return out


def affected(fault: Fault, drones: Sequence[str]) -> list[str]:
    """The drones a fault makes hover (or land) until they plan again."""
    if fault.kind in ("agent-kill", "link-cut"):
        return [fault.target]
    if fault.kind == "recorder-kill":
        return []
    return list(drones)


# --------------------------------------------------------------------------- the invariants (pure)
PLAN_TOL_M = 1.0
"""A drone is flying its plan while its true position is this close to what its newest plan predicted for now."""
LEVEL_RAD = math.radians(3.0)
"""A drone hovers when level: roll and pitch under this (a Bebop's hover command levels it)."""
RECORDING_LOSS_S = 1.25
"""A recording ends at most this long before the run (or its recorder's kill) did: flushed every 0.5 s, and the
last messages' delivery."""
COMMAND_TIMEOUT_S = 2.0


@dataclass
class Track:
    """One drone's true states sampled from its emulator: wall times (Unix s), positions (K, 3), roll and pitch
    (rad), flying states, horizontal speeds (m/s)."""

    t: np.ndarray
    p: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    flying: list[str]
    speed: np.ndarray


@dataclass
class Command:
    """An operator command: sent at `t` (run s) to `drone`; `outcome` ``applied``, ``refused`` or ``unanswered``."""

    t: float
    drone: str
    verb: str
    what: str
    outcome: str = "pending"
    line: str = ""
    answered_s: float | None = None


@dataclass
class Segment:
    """One recorder's file: whether it read to its end, its messages, its last log time (Unix s), when it was
    killed (Unix s; None: stopped at the run's end)."""

    path: str
    readable: bool
    messages: int
    last_s: float | None
    killed_at: float | None = None
    error: str = ""


@dataclass
class ChaosRun:
    """Everything the checker needs of a run; times are Unix seconds but for faults and commands (run seconds from
    ``t0``); ``end``: the wall time of the shot's last tick (the coordinator's clock). ``plans``: per drone,
    ``(arrival, wall time of states[0], dt, positions (n+1, 3))`` in arrival order; ``resumed``: per fault index
    and drone, the run time of its first plan after the fault was mended."""

    t0: float
    end: float
    drones: dict[str, float]                       # name -> radius (m)
    tracks: dict[str, Track]
    plans: dict[str, list[tuple[float, float, float, np.ndarray]]]
    shot_time: Callable[[float], float]            # wall time -> shot time (the actors' clock)
    subjects: list[tuple[str, Any, np.ndarray]]    # (name, position(t) -> xyz, radii)
    obstacles: list[tuple[np.ndarray, np.ndarray]]
    faults: list[Fault]
    mended: dict[int, float]                       # fault index -> run time it was mended
    resumed: dict[int, dict[str, float]]
    commands: list[Command]
    segments: list[Segment]


def _episodes(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of every run of True."""
    out, start = [], None
    for i, v in enumerate(mask):
        if v and start is None:
            start = i
        elif not v and start is not None:
            out.append((start, i - 1))
            start = None
    if start is not None:
        out.append((start, len(mask) - 1))
    return out


def _collisions(run: ChaosRun) -> tuple[list[dict], float | None]:
    out: list[dict] = []
    names = list(run.tracks)
    min_sep = None
    for a_i, a in enumerate(names):
        ta = run.tracks[a]
        for b in names[a_i + 1:]:
            tb = run.tracks[b]
            n = min(len(ta.t), len(tb.t))
            if n == 0:
                continue
            pb = np.column_stack([np.interp(ta.t[:n], tb.t, tb.p[:, k]) for k in range(3)])
            d = np.linalg.norm(ta.p[:n] - pb, axis=1)
            min_sep = float(d.min()) if min_sep is None else min(min_sep, float(d.min()))
            need = run.drones[a] + run.drones[b]
            for i, j in _episodes(d < need):
                out.append({"t": round(ta.t[i] - run.t0, 2), "what": f"{a} and {b} {d[i:j + 1].min():.2f} m apart "
                            f"(radii {need:.2f} m) for {ta.t[j] - ta.t[i] + 0.05:.2f} s", "pair": [a, b]})
    for a, tr in run.tracks.items():
        if len(tr.t) == 0:
            continue
        for name, position, radii in run.subjects:
            centres = np.array([position(run.shot_time(w)) for w in tr.t], dtype=float)
            c = ellipsoid_clearance(tr.p, centres, radii)
            for i, j in _episodes(c < 1.0):
                out.append({"t": round(tr.t[i] - run.t0, 2), "what": f"{a} inside {name}'s ellipsoid "
                            f"(clearance {c[i:j + 1].min():.2f})", "pair": [a, name]})
        for k, (centre, radii) in enumerate(run.obstacles):
            c = ellipsoid_clearance(tr.p, centre, radii)
            for i, j in _episodes(c < 1.0):
                out.append({"t": round(tr.t[i] - run.t0, 2), "what": f"{a} inside obstacle {k} "
                            f"(clearance {c[i:j + 1].min():.2f})", "pair": [a, f"obstacle {k}"]})
    return out, min_sep


def _windows(run: ChaosRun, drone: str) -> list[tuple[float, float, float, int]]:
    """(start, failsafe deadline, end) in wall time of every fault window of `drone`, and the fault's index: from
    the fault to its first plan after the fault was mended (the run's end if it never planned again)."""
    out = []
    for k, f in enumerate(run.faults):
        if drone not in affected(f, list(run.drones)):
            continue
        start = run.t0 + f.t
        resumed = run.resumed.get(k, {}).get(drone)
        end = run.end if resumed is None else run.t0 + resumed
        out.append((start, start + FAILSAFE_S[f.kind], max(end, start), k))
    return out


def _predicted(plans: list[tuple[float, float, float, np.ndarray]], arrivals: np.ndarray, w: float) -> np.ndarray | None:
    """Where the newest plan that had arrived by `w` put the drone at `w`; None if none, or `w` past its horizon."""
    i = int(np.searchsorted(arrivals, w, side="right")) - 1
    if i < 0:
        return None
    _, base, dt, pos = plans[i]
    s = (w - base) / dt
    if s > len(pos) - 1:
        return None
    s = max(0.0, s)
    k = min(int(s), len(pos) - 2) if len(pos) > 1 else 0
    if len(pos) == 1:
        return pos[0]
    frac = s - k
    return pos[k] * (1.0 - frac) + pos[k + 1] * frac


SPEED_TOL_MPS = 0.1
"""A hovering drone's speed does not rise: at most this above where it was at its failsafe's time (drag slows it)."""
DOWN = ("landed", "landing", "emergency", "emergency_landing")


def _flight_violations(run: ChaosRun) -> tuple[list[dict], dict[str, Any]]:
    """Every episode of a drone neither flying its plan nor hovering or landed (outside faults), and of one not
    hovering (level, its speed not rising) or landed in a fault's window after its failsafe time; and what was
    judged: samples on their plan, hovering in a window, the largest distance from the plan outside the windows."""
    out: list[dict] = []
    judged = {"samples": 0, "on_plan": 0, "hovering_in_windows": 0, "in_failsafe_time": 0, "max_off_plan_m": 0.0}
    for drone, tr in run.tracks.items():
        plans = run.plans.get(drone, [])
        arrivals = np.array([p[0] for p in plans], dtype=float)
        wins = _windows(run, drone)
        ref: dict[int, float] = {}   # per fault window: the drone's speed at its failsafe time
        bad_kind: list[str | None] = []
        detail: list[str] = []
        for i, w in enumerate(tr.t):
            judged["samples"] += 1
            down = tr.flying[i] in DOWN
            level = abs(tr.roll[i]) <= LEVEL_RAD and abs(tr.pitch[i]) <= LEVEL_RAD
            inside = [(s, dl, e, k) for s, dl, e, k in wins if s <= w < e]
            if any(w < dl for _s, dl, _e, _k in inside):
                judged["in_failsafe_time"] += 1
                bad_kind.append(None)
                detail.append("")
                continue
            if inside:
                k = inside[0][3]
                v0 = ref.setdefault(k, float(tr.speed[i]))
                ok = down or (level and tr.speed[i] <= v0 + SPEED_TOL_MPS)
                judged["hovering_in_windows"] += bool(ok)
                f = run.faults[k]
                bad_kind.append(None if ok else f"not hovering after {f.kind}")
                detail.append(f"tilted {math.degrees(max(abs(tr.roll[i]), abs(tr.pitch[i]))):.1f} deg, "
                              f"{tr.speed[i]:.2f} m/s (from {v0:.2f}) {w - run.t0 - f.t:.1f} s after {f.kind} "
                              f"on {f.target}")
                continue
            pred = _predicted(plans, arrivals, w)
            off = None if pred is None else float(np.linalg.norm(tr.p[i] - pred))
            if off is not None:
                judged["max_off_plan_m"] = max(judged["max_off_plan_m"], off)
                judged["on_plan"] += off <= PLAN_TOL_M
            ok = down or (off is not None and off <= PLAN_TOL_M) or (off is None and level)
            bad_kind.append(None if ok else "off its plan")
            detail.append("no plan in force, and not level" if off is None else f"{off:.2f} m from its plan")
        i = 0
        while i < len(bad_kind):
            if bad_kind[i] is None:
                i += 1
                continue
            j = i
            while j + 1 < len(bad_kind) and bad_kind[j + 1] == bad_kind[i]:
                j += 1
            out.append({"t": round(float(tr.t[i] - run.t0), 2), "kind": bad_kind[i], "drone": drone,
                        "what": f"{detail[i]}, for {tr.t[j] - tr.t[i]:.2f} s"})
            i = j + 1
    judged["max_off_plan_m"] = round(judged["max_off_plan_m"], 3)
    return out, judged


def _unreachable(run: ChaosRun, drone: str, t: float) -> str | None:
    """Why `drone`'s agent could not answer at run time `t` (its agent killed, the router down), or None."""
    for k, f in enumerate(run.faults):
        if f.kind not in ("agent-kill", "router-restart") or (f.kind == "agent-kill" and f.target != drone):
            continue
        back = run.resumed.get(k, {}).get(drone)
        end = run.end - run.t0 if back is None else back
        if f.t - COMMAND_TIMEOUT_S <= t <= end:
            return f"{f.kind} on {f.target} at {f.t:.1f} s"
    return None


def _command_violations(run: ChaosRun) -> list[dict]:
    out = []
    for c in run.commands:
        if c.outcome in ("applied", "refused"):
            continue
        why = _unreachable(run, c.drone, c.t)
        if c.outcome == "unanswered" and why is not None:
            continue   # sent while its agent or the router was down: the tool said nobody answered, in its time
        out.append({"t": round(c.t, 2), "kind": "command not answered", "drone": c.drone,
                    "what": f"{c.verb} {c.what}: {c.outcome} ({c.line})"})
    return out


def _recording_violations(run: ChaosRun) -> tuple[list[dict], bool]:
    out: list[dict[str, Any]] = []
    for seg in run.segments:
        if not seg.readable:
            out.append({"t": None, "kind": "recording unreadable", "drone": None, "what": f"{seg.path}: {seg.error}"})
            continue
        until = run.end if seg.killed_at is None else seg.killed_at
        if seg.last_s is None or seg.last_s < until - RECORDING_LOSS_S:
            lost = "everything" if seg.last_s is None else f"{until - seg.last_s:.2f} s"
            how = "the run's end" if seg.killed_at is None else "its recorder's kill"
            out.append({"t": round(until - run.t0, 2), "kind": "recording short", "drone": None,
                        "what": f"{seg.path}: ends {lost} before {how} (at most {RECORDING_LOSS_S:g} s)"})
    return out, not out and bool(run.segments)


def check_invariants(run: ChaosRun) -> dict[str, Any]:
    """The verdict of a run: ``{"collisions", "collision_list", "invariant_violations", "recording_readable",
    "min_drone_separation_m", "judged"}``; every violation ``{"t" (run s), "kind", "drone", "what"}``."""
    collisions, min_sep = _collisions(run)
    rec, readable = _recording_violations(run)
    flight, judged = _flight_violations(run)
    violations = [*flight, *_command_violations(run), *rec]
    violations.sort(key=lambda v: (v["t"] is None, v["t"] or 0.0))
    return {"collisions": len(collisions), "collision_list": collisions, "invariant_violations": violations,
            "recording_readable": readable, "min_drone_separation_m": None if min_sep is None else round(min_sep, 3),
            "judged": judged}


# --------------------------------------------------------------------------- the shell
SAMPLE_PERIOD_S = 0.05


def read_segment(path: Path, killed_at: float | None) -> Segment:
    """Read a recording front to back (a killed recorder's file as far as it is whole)."""
    from studio.recording.replay import read_skyrail

    n, last = 0, None
    try:
        for log_ns, _kind, _key, _data in read_skyrail(path):
            n += 1
            last = log_ns / 1e9
    except Exception as exc:  # noqa: BLE001 - any failure to read is the finding
        return Segment(str(path), False, n, last, killed_at, f"{exc.__class__.__name__}: {exc}")
    return Segment(str(path), True, n, last, killed_at)


class Driver:
    """Fires the schedule's faults and mends them, sends the operator's commands, samples the emulated drones' true
    states and collects the plans: called by the run's loop every 50 ms (``DemoConfig.watch``)."""

    def __init__(self, shot: Any, shot_arg: str, out: Path, faults: list[Fault], emulators: dict[str, Any],
                 commands: list[Command], stream: Any) -> None:
        from protocol.keys import ShotKeys

        self.shot = shot
        self.shot_arg = shot_arg
        self.out = out
        self.faults = faults
        self.emulators = emulators
        self.commands = commands
        self.stream = stream
        self.keys = ShotKeys.for_shot(shot)
        self.t0: float | None = None
        self.cluster: Any = None
        self.collector: Any = None
        self.fired: set[int] = set()
        self.mended: dict[int, float] = {}
        self.sent: set[int] = set()
        self.segments: list[tuple[Path, float | None]] = []
        self.lock = threading.Lock()
        self.samples: dict[str, list[tuple[float, np.ndarray, str]]] = {n: [] for n in emulators}
        self.plans: dict[str, list[tuple[float, int, float, float, np.ndarray]]] = {n: [] for n in emulators}
        self.session: Any = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.end: float | None = None
        self.watch_from: float | None = None
        self.mocap_on = True                 # the studio's motion capture of the drones (stopped with the scene's)
        self._newest_round = (0.0, time.time())   # (shot time, wall start) of the newest round seen

    # -------------------------------------------------------------- background: true states, plans
    def _sample(self) -> None:
        """Every 50 ms: each drone's true state, and (unless motion capture is stopped) the studio's motion capture
        of it (a Bebop reports no position: its agent's estimate takes these fixes, as in a studio)."""
        from protocol.messages import MocapMsg, encode

        while not self._stop.wait(SAMPLE_PERIOD_S):
            now = time.time()
            r_t, r_wall = self._newest_round
            t_shot = r_t + min(max(0.0, now - r_wall), self.shot.dt)
            for name, emu in self.emulators.items():
                x, fs = emu.call(lambda core: (np.array(core.true_state, dtype=float), core.flying_state))
                with self.lock:
                    self.samples[name].append((now, x, fs))
                if self.session is not None and self.mocap_on and self.watch_from is not None:
                    msg = MocapMsg(name=name, t=t_shot, position=(float(x[0]), float(x[1]), float(x[2])))
                    try:
                        self.session.put(self.keys.mocap(name), encode(msg))
                    except Exception as exc:  # noqa: BLE001 - the router gone: the capture goes on without it
                        log.debug("mocap of %s not sent: %s", name, exc)

    def _open_session(self) -> None:
        from protocol.messages import PlanMsg, decode
        from protocol.zenoh_glue import open_session

        self.session = open_session(self.cluster.client_config("operator"))

        def on_plan(sample: Any) -> None:
            msg = decode(sample.payload.to_bytes(), PlanMsg, str(sample.key_expr))
            if msg is None or msg.drone not in self.plans:
                return
            pos = np.asarray(msg.states, dtype=float).reshape(msg.n + 1, msg.nx)[:, :3].copy()
            with self.lock:
                self.plans[msg.drone].append((time.time(), msg.tick, msg.t0, msg.dt, pos))

        self._sub = self.session.declare_subscriber(self.keys.all_plans, on_plan)
        self.watch_from = time.time() + 0.5   # the drones are judged from here on: every plan since then is known

    def start(self) -> None:
        self._threads = [threading.Thread(target=self._sample, name="chaos-sampler", daemon=True)]
        for th in self._threads:
            th.start()

    def stop(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=5.0)
        if self.session is not None:
            try:
                self.session.close()
            except Exception:  # noqa: BLE001 - closing at the end: nothing left to do with it
                pass

    # -------------------------------------------------------------- the loop's call
    def _start_recorder(self) -> None:
        k = len(self.segments)
        path = self.out / ("shot.mcap" if k == 0 else f"shot.{k}.mcap")
        self.segments.append((path, None))
        self.cluster.start("recorder", ["record", str(path), "--force", "--shot", self.shot_arg])

    def __call__(self, cluster: Any, collector: Any) -> None:
        if self.t0 is None:
            self.cluster, self.collector = cluster, collector
            self.t0 = time.time()
            self._start_recorder()
            threading.Thread(target=self._open_session, name="chaos-operator", daemon=True).start()
        if collector.rounds:
            newest = collector.rounds[max(collector.rounds)]
            self._newest_round = (float(newest.t), float(newest.wall_start))
        if self.shot.ticks - 1 in collector.rounds:
            if self.end is None:
                self.end = time.time()
            return
        now = time.time() - self.t0
        for k, f in enumerate(self.faults):
            if k not in self.fired and now >= f.t:
                self.fired.add(k)
                self._fire(f)
                print(f"skyrail chaos: {now:7.1f} s  {f.kind:<16} {f.target:<12} for {f.outage_s:.1f} s",
                      file=self.stream, flush=True)
            if k in self.fired and k not in self.mended and now >= f.mend_t:
                self.mended[k] = now
                self._mend(f)
        for k, c in enumerate(self.commands):
            if k not in self.sent and now >= c.t and self.session is not None:
                self.sent.add(k)
                threading.Thread(target=self._send, args=(c, now), name="chaos-command", daemon=True).start()

    def _fire(self, f: Fault) -> None:
        cl = self.cluster
        if f.kind == "agent-kill":
            cl.kill(f"agent-{f.target}")
        elif f.kind == "coordinator-stop":
            cl.signal("coordinator", signal.SIGSTOP)
        elif f.kind == "router-restart":
            cl.kill("router")
        elif f.kind == "recorder-kill":
            cl.kill("recorder")
            path, _ = self.segments[-1]
            self.segments[-1] = (path, time.time())
        elif f.kind == "link-cut":
            self.emulators[f.target].cut_link(True)
        elif f.kind == "mocap-stop":
            cl.kill("scene")
            self.mocap_on = False

    def _mend(self, f: Fault) -> None:
        cl = self.cluster
        if f.kind in ("agent-kill", "router-restart", "mocap-stop"):
            cl.restart({"agent-kill": f"agent-{f.target}", "router-restart": "router", "mocap-stop": "scene"}[f.kind])
            self.mocap_on = self.mocap_on or f.kind == "mocap-stop"
        elif f.kind == "coordinator-stop":
            cl.signal("coordinator", signal.SIGCONT)
        elif f.kind == "recorder-kill":
            self._start_recorder()
        elif f.kind == "link-cut":
            self.emulators[f.target].cut_link(False)

    def _send(self, c: Command, sent_at: float) -> None:
        from protocol.messages import FramingCmd
        from studio.ops.setcmd import send_command

        subject, screen = c.what.split("@")
        sx, sy = (float(v) for v in screen.split(","))
        cmd = FramingCmd(drone=c.drone, subject=subject, screen=(sx, sy), request_id=f"chaos-{c.drone}-{c.t:.2f}")
        try:
            outcome = send_command(self.session, self.keys, cmd, "framing", timeout=COMMAND_TIMEOUT_S)
        except Exception as exc:  # noqa: BLE001 - the session failing (the router gone) is an outcome too
            c.outcome, c.line = "unanswered", f"{exc.__class__.__name__}: {exc}"
        else:
            c.line = outcome.line
            c.outcome = "applied" if outcome.applied else "unanswered" if outcome.line.startswith("nobody") else "refused"
        c.answered_s = round(time.time() - self.t0 - sent_at, 3) if self.t0 is not None else None

    # -------------------------------------------------------------- after the run
    def chaos_run(self, shot: Any) -> ChaosRun:
        assert self.t0 is not None
        rounds = sorted(self.collector.rounds.values(), key=lambda r: r.wall_start)
        # the run's end: its last tick as the coordinator clocked it (this process may see that round late, or never
        # when the coordinator exits after its last tick: the time it noticed is not the end)
        end = rounds[-1].wall_start + shot.dt if rounds else (self.end or time.time())
        r_wall = np.array([r.wall_start for r in rounds], dtype=float)
        r_t = np.array([r.t for r in rounds], dtype=float)
        by_tick = {r.tick: r for r in rounds}

        def shot_time(w: float) -> float:
            i = int(np.searchsorted(r_wall, w, side="right")) - 1
            if i < 0:
                return 0.0
            return float(r_t[i] + min(w - r_wall[i], shot.dt))

        from vehicle import model

        tracks = {}
        with self.lock:
            since = self.watch_from or self.t0
            for name, all_ss in self.samples.items():
                ss = [s for s in all_ss if since <= s[0] <= end]
                xs = np.array([x for _, x, _ in ss], dtype=float).reshape(-1, model.NX)
                tracks[name] = Track(np.array([t for t, _, _ in ss], dtype=float), xs[:, :3], xs[:, model.ROLL],
                                     xs[:, model.PITCH], [fs for _, _, fs in ss], np.hypot(xs[:, model.VX], xs[:, model.VY]))
            plans: dict[str, list[tuple[float, float, float, np.ndarray]]] = {}
            resumed: dict[int, dict[str, float]] = {}
            for name, ps in self.plans.items():
                rows = []
                for arrival, tick, t0, dt, pos in ps:
                    r = by_tick.get(tick)
                    base = arrival if r is None else r.wall_start + (t0 - r.t)
                    rows.append((arrival, base, dt, pos))
                plans[name] = rows
                arrivals = [a for a, *_ in rows]
                for k, f in enumerate(self.faults):
                    if k in self.mended and name in affected(f, list(self.emulators)):
                        w = self.t0 + self.mended[k]
                        i = int(np.searchsorted(arrivals, w, side="right"))
                        if i < len(arrivals):
                            resumed.setdefault(k, {})[name] = round(arrivals[i] - self.t0, 3)
        segments = [read_segment(p, killed) for p, killed in self.segments]
        return ChaosRun(t0=self.t0, end=end, drones={d.name: float(d.radius) for d in shot.drones}, tracks=tracks,
                        plans=plans, shot_time=shot_time,
                        subjects=[(s.name, s.position, np.asarray(s.radii, dtype=float)) for s in shot.subjects],
                        obstacles=[(np.asarray(o.center, dtype=float), np.asarray(o.radii, dtype=float))
                                   for o in (shot.obstacles or [])],
                        faults=self.faults, mended=dict(self.mended), resumed=resumed, commands=self.commands,
                        segments=segments)


def operator_commands(seed: int, shot: Any, duration_s: float, count: int = 8) -> list[Command]:
    """`count` framing edits at drawn times (seeded), each to a drawn drone; the last names a subject the shot does
    not have (the agent must refuse it). Pure."""
    rng = random.Random(f"commands-{int(seed)}")
    out = []
    span = duration_s - LEAD_S - TAIL_S
    for i in range(count):
        d = rng.choice(list(shot.drones))
        subject = d.framing[0].subject if i < count - 1 else "nobody-here"
        t = LEAD_S + span * (i + rng.random()) / count
        out.append(Command(round(t, 2), d.name, "framing",
                           f"{subject}@{rng.uniform(0.4, 0.6):.2f},{rng.uniform(0.4, 0.6):.2f}"))
    return out


def format_table(faults: list[Fault], mended: Mapping[int, float], resumed: Mapping[int, Mapping[str, float]]) -> str:
    head = f"{'t s':>7} {'kind':<16} {'target':<12} {'outage s':>8} {'planning again after s':>22}"
    rows = [head, "-" * len(head)]
    for k, f in enumerate(faults):
        back = resumed.get(k, {})
        again = "-" if not back else f"{max(back.values()) - f.t:.1f}"
        if f.kind == "recorder-kill":
            again = "n/a"
        rows.append(f"{f.t:7.1f} {f.kind:<16} {f.target:<12} {f.outage_s:8.1f} {again:>22}")
    return "\n".join(rows)


def main(shot_arg: str, *, seed: int, faults: int, minutes: float, out: Path, json_path: Path | None = None,
         drones: int | None = None, stream: Any = None) -> int:
    """``skyrail chaos``: 0 when every invariant held, 1 when one failed (or a process failed)."""
    import msgspec

    from bebop_bridge.emulator import BebopEmulator
    from protocol.shot import resolve_shot
    from protocol.shot_toml import shot_to_toml
    from studio.run.cluster import ChildFailed
    from studio.run.launcher import DemoConfig, run_distributed
    from studio.run.soak import soak_shot
    from vehicle import model

    stream = stream or sys.stdout
    shot = soak_shot(resolve_shot(shot_arg), minutes)
    if drones is not None:
        if not 1 <= drones <= len(shot.drones):
            raise ValueError(f"--drones: from 1 to the shot's {len(shot.drones)}, got {drones}")
        keep = {d.name for d in shot.drones[:drones]}
        shot = msgspec.structs.replace(shot, drones=shot.drones[:drones],
                                       events=[e for e in shot.events if e.drone in keep])
    shot = msgspec.structs.replace(shot, name=shot.name.replace("(soak)", "(chaos)"))
    names = [d.name for d in shot.drones]
    schedule = chaos_schedule(seed, faults, shot.duration, names)
    commands = operator_commands(seed, shot, shot.duration)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    shot_file = out / "chaos.toml"
    shot_file.write_text(shot_to_toml(shot))
    emulators = {d.name: BebopEmulator(shot.vehicle, model.hover_state(d.start, d.yaw, d.gimbal_tilt)).start()
                 for d in shot.drones}
    driver = Driver(shot, str(shot_file.resolve()), out, schedule, emulators, commands, stream)
    cfg = DemoConfig(shot=shot, shot_arg=str(shot_file.resolve()), out=out, realtime=True, report=False,
                     pictures=False, progress=False, label="chaos", watch=driver, link="bebop://",
                     agent_links={n: e.uri for n, e in emulators.items()})
    print(f"skyrail chaos: {shot.name!r}, {len(names)} emulated drone(s), {minutes:g} min in real time, seed {seed}: "
          f"{faults} fault(s) ({', '.join(sorted({f.kind for f in schedule}))}), {len(commands)} operator commands",
          file=stream, flush=True)

    async def run() -> dict:
        result = await run_distributed(cfg, stream=stream)
        return {"turns": len(result.collector.traces), "missed_deadlines": result.collector.missed_deadlines,
                "wall_s": round(result.wall_s, 1)}

    driver.start()
    try:
        got = asyncio.run(run())
    except ChildFailed as exc:
        print(f"skyrail chaos: a process failed: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        driver.stop()
        for e in emulators.values():
            e.stop()
    if driver.t0 is None:
        print("skyrail chaos: the shot never started", file=sys.stderr, flush=True)
        return 1
    chaos = driver.chaos_run(shot)
    verdict = check_invariants(chaos)
    report = {
        "seed": int(seed), "minutes": float(minutes), "drones": names,
        "faults": [{**asdict(f), "mended_t": None if k not in chaos.mended else round(chaos.mended[k], 2),
                    "resumed_t": chaos.resumed.get(k, {})}
                   for k, f in enumerate(schedule)],
        "collisions": verdict["collisions"], "collision_list": verdict["collision_list"],
        "invariant_violations": verdict["invariant_violations"],
        "recording_readable": verdict["recording_readable"],
        "recording": [asdict(s) for s in chaos.segments],
        "commands": [asdict(c) for c in commands],
        "min_drone_separation_m": verdict["min_drone_separation_m"], "judged": verdict["judged"],
        **got,
    }
    print(format_table(schedule, chaos.mended, chaos.resumed), file=stream)
    answered = sum(c.outcome in ("applied", "refused") for c in commands)
    print(f"commands: {answered} of {len(commands)} answered "
          f"({sum(c.outcome == 'applied' for c in commands)} applied, {sum(c.outcome == 'refused' for c in commands)} "
          f"refused); recording: {len(chaos.segments)} file(s), "
          f"{sum(s.messages for s in chaos.segments)} messages, readable: {verdict['recording_readable']}; "
          f"turns {got['turns']}, missed deadlines {got['missed_deadlines']}", file=stream)
    sep = verdict["min_drone_separation_m"]
    j = verdict["judged"]
    print(f"true states: {j['samples']} samples judged, {j['on_plan']} on their plan (at most "
          f"{j['max_off_plan_m']:.2f} m off outside the faults), {j['hovering_in_windows']} hovering or landed after a "
          f"fault, {j['in_failsafe_time']} within a failsafe's time", file=stream)
    print(f"collisions {verdict['collisions']}, closest drones {'-' if sep is None else f'{sep:.2f} m'}; "
          f"invariant violations {len(verdict['invariant_violations'])}", file=stream)
    for v in verdict["collision_list"][:20]:
        print(f"  collision at {v['t']:.1f} s: {v['what']}", file=stream)
    for v in verdict["invariant_violations"][:40]:
        t = "-" if v["t"] is None else f"{v['t']:.1f} s"
        print(f"  {t}: {v['kind']}{'' if v['drone'] is None else ' (' + v['drone'] + ')'}: {v['what']}", file=stream)
    ok = verdict["collisions"] == 0 and not verdict["invariant_violations"] and verdict["recording_readable"]
    print(f"verdict: {'every invariant held' if ok else 'an invariant FAILED'}", file=stream, flush=True)
    text = json.dumps(report, indent=2, default=_plain)
    (out / "chaos.json").write_text(text)
    if json_path is not None:
        Path(json_path).write_text(text)
    print(f"chaos.json: {out / 'chaos.json'}", file=stream, flush=True)
    return 0 if ok else 1


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    raise TypeError(f"not JSON: {v!r}")

