"""The ``fake://`` link: a simulated Bebop 2 (the planner's own model) reporting its state like a drone, lockstep or real time.

Lockstep (the default) is deterministic: the drone moves only in :meth:`FakeLink.advance` (or
:meth:`FakeLink.wait`), in steps of ``dt_s`` of simulated time, and blocking commands advance
that clock themselves until the drone confirms or the timeout (simulated seconds) passes. With
``realtime=True`` a thread steps it every ``dt_s`` of wall time instead.

``latency_s`` delays inputs (they act ``latency_s`` after :meth:`send_inputs`) and telemetry
(:meth:`state` reports the drone as it was ``latency_s`` ago); take-off, landing and emergency
act at once. ``noise_std`` adds Gaussian noise to the reported positions and velocities.

``plant`` says what flies it: the planner's own model (the default) or rotorpy's multirotor with a
Bebop-like autopilot, in wind (``fake://?plant=rotorpy&wind=3&gusts=1``; see :mod:`bebop_bridge.plant`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from bebop_bridge.arsdk import FlyingState
from bebop_bridge.link import DroneLink, LinkDriver, LinkError, LinkState, opt_bool, opt_float, opt_int, register_driver
from bebop_bridge.mapping import settings_from_vehicle
from bebop_bridge.plant import PLANT_URI_OPTIONS, PlantSpec, plant_from_options
from bebop_bridge.safety import STALE_INPUT_S, InputWatchdog, sanitize_inputs
from vehicle import model

__all__ = ["FakeLink", "BATTERY_DRAIN_PER_S"]

log = logging.getLogger(__name__)

BATTERY_DRAIN_PER_S = 1.0 / 15.0
"""Percent per second of flight (a Bebop 2 flies about 25 minutes)."""

_EPS = 1e-9


def _state_name(fs: FlyingState) -> str:
    return fs.name.lower()


class FakeLink(DroneLink):
    """The simulated twin behind a :class:`DroneLink` (see the module docstring for time and latency)."""

    def __init__(
        self,
        vehicle,
        *,
        dt_s: float,
        x0=None,
        uri: str = "fake://",
        noise_std: float = 0.0,
        latency_s: float = 0.0,
        seed: int = 0,
        realtime: bool = False,
        takeoff_height_m: float = 1.0,
        ground_z: float = 0.0,
        watchdog_s: float = STALE_INPUT_S,
        battery_percent: float = 100.0,
        plant: PlantSpec | None = None,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError("dt_s must be positive")
        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise ValueError("latency_s must be >= 0")
        self.uri = uri
        self.realtime = bool(realtime)
        self.dt_s = float(dt_s)
        self.latency_s = float(latency_s)
        if x0 is None:
            x0 = model.hover_state((0.0, 0.0, ground_z))
        from bebop_bridge.flight import FlightSim  # the twin's dynamics (CasADi): not needed to read a URI

        self.plant = plant if plant is not None else PlantSpec()
        self.flight = FlightSim(x0, vehicle, noise_std=noise_std, seed=seed, ground_z=ground_z,
                                takeoff_height_m=takeoff_height_m, plant=self.plant)
        self.settings = settings_from_vehicle(vehicle)
        self._settings_dict = self.settings.as_dict()
        self._watchdog = InputWatchdog(watchdog_s)
        self._battery = float(battery_percent)
        self._t = 0.0
        self._pending: deque[tuple[float, np.ndarray]] = deque()
        self._history: deque[tuple[float, np.ndarray, FlyingState, int]] = deque()
        self._record()
        self.applied = np.zeros(model.NU)  # the input flown in the last step (after watchdog)
        self._cond = threading.Condition(threading.RLock())
        self._connected = False
        self._closed = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ------------------------------------------------------------------ lifecycle
    def connect(self, timeout_s: float = 5.0) -> None:
        with self._cond:
            if self._closed:
                raise LinkError(f"{self.uri}: link is closed")
            if self._connected:
                return
            self._connected = True
        if self.realtime:
            self._thread = threading.Thread(target=self._run, name="fake-link", daemon=True)
            self._thread.start()
        log.info("%s: connected (%s)", self.uri, "real time" if self.realtime else "lockstep")

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
        with self._cond:
            self._connected = False
            self._closed = True
            self._cond.notify_all()

    def _require_connected(self, what: str) -> None:
        if not self._connected:
            state = "closed" if self._closed else "not connected"
            raise LinkError(f"{self.uri}: cannot {what}: link {state}")

    # ------------------------------------------------------------------ time
    def advance(self, dt_s: float) -> None:
        """Lockstep: simulate ``dt_s`` seconds (in steps of at most the link's ``dt_s``)."""
        if self.realtime:
            raise LinkError(f"{self.uri}: advance() is for lockstep links; this one runs in real time")
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError("dt_s must be >= 0")
        with self._cond:
            self._require_connected("advance")
            remaining = float(dt_s)
            while remaining > _EPS:
                h = min(self.dt_s, remaining)
                self._step(h)
                remaining -= h

    def wait(self, duration_s: float) -> None:
        if self.realtime:
            time.sleep(max(0.0, duration_s))
        else:
            self.advance(duration_s)

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += self.dt_s
            delay = next_t - time.monotonic()
            if delay > 0:
                if self._stop.wait(delay):
                    break
            elif delay < -5 * self.dt_s:  # fell far behind (a stalled machine): do not race to catch up
                next_t = time.monotonic()
            try:
                with self._cond:
                    self._step(self.dt_s)
            except Exception:  # pragma: no cover - a bug: keep the link alive, say so
                log.exception("%s: simulation step failed", self.uri)

    def _step(self, h: float) -> None:
        t = self._t
        while self._pending and self._pending[0][0] <= t + _EPS:
            t_eff, u = self._pending.popleft()
            self._watchdog.feed(u, t_eff)
        u = self._watchdog.command(t)
        self.applied = u
        was_airborne = self.flight.flying_state != FlyingState.LANDED
        self.flight.step(u, h)
        if was_airborne:
            self._battery = max(0.0, self._battery - BATTERY_DRAIN_PER_S * h)
        self._t = t + h
        self._record()
        self._cond.notify_all()

    def _record(self) -> None:
        self._history.append((self._t, self.flight.measure(), self.flight.flying_state, int(math.ceil(self._battery))))
        horizon = self._t - self.latency_s
        while len(self._history) > 1 and self._history[1][0] <= horizon + _EPS:
            self._history.popleft()

    # ------------------------------------------------------------------ inputs and state
    def send_inputs(self, u) -> None:
        u = sanitize_inputs(u)
        with self._cond:
            self._require_connected("send inputs")
            if self.latency_s > 0:
                self._pending.append((self._t + self.latency_s, u))
            else:
                self._watchdog.feed(u, self._t)

    def state(self) -> LinkState:
        with self._cond:
            t_meas, x, fs, battery = self._history[0]
            return LinkState(
                t=self._t,
                x=x,
                flying_state=_state_name(fs),
                battery_percent=battery,
                link_ok=self._connected,
                settings=self._settings_dict,
                inputs_stale=self._watchdog.stale(self._t),
                t_meas=t_meas,
            )

    def true_state(self) -> np.ndarray:
        with self._cond:
            return self.flight.state

    def set_position_fix(self, p_world) -> None:
        """Accepted and checked, but unused: the twin's position is known exactly."""
        p = np.asarray(p_world, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"a position fix is 3 finite numbers, got {p_world!r}")

    # ------------------------------------------------------------------ flying-state commands
    def _command(self, what: str, act: Callable[[], bool], done: Callable[[str], bool], timeout_s: float) -> None:
        with self._cond:
            self._require_connected(what)
            if done(self.state().flying_state):
                return
            act()
            self._wait_for(what, done, timeout_s)

    def _wait_for(self, what: str, done: Callable[[str], bool], timeout_s: float) -> None:
        """Wait (lockstep: simulate) until ``done(flying_state)``; LinkError after ``timeout_s``."""
        if self.realtime:
            deadline = time.monotonic() + timeout_s
            while not done(self.state().flying_state):
                left = deadline - time.monotonic()
                if left <= 0 or not self._connected:
                    break
                self._cond.wait(min(left, 0.1))
        else:
            elapsed = 0.0
            while not done(self.state().flying_state) and elapsed < timeout_s - _EPS:
                h = min(self.dt_s, timeout_s - elapsed)
                self._step(h)
                elapsed += h
        fs = self.state().flying_state
        if not done(fs):
            if not self._connected:
                raise LinkError(f"{self.uri}: {what}: link closed while waiting for the drone")
            raise LinkError(f"{self.uri}: {what} not confirmed within {timeout_s:g} s (flying state: {fs})")

    def takeoff(self, timeout_s: float = 10.0) -> None:
        self._command("takeoff", self.flight.takeoff, lambda fs: fs in ("hovering", "flying"), timeout_s)

    def land(self, timeout_s: float = 15.0) -> None:
        def act() -> bool:
            self._watchdog.reset()
            self._pending.clear()
            return self.flight.land()

        self._command("land", act, lambda fs: fs == "landed", timeout_s)

    def emergency(self, timeout_s: float = 3.0) -> None:
        with self._cond:
            self._require_connected("emergency")
            self.flight.emergency()
            self._wait_for("emergency", lambda fs: fs in ("emergency", "landed"), timeout_s)


def _open(vehicle, *, dt_s: float, x0=None, uri: str, host=None, port=None, **options) -> FakeLink:
    return FakeLink(vehicle, dt_s=dt_s, x0=x0, uri=uri, **plant_from_options(options, uri))


register_driver(LinkDriver(
    scheme="fake",
    options={
        "noise": ("noise_std", opt_float(minimum=0.0)),
        "latency_ms": ("latency_s", opt_float(minimum=0.0, then=lambda ms: ms / 1000.0)),
        "seed": ("seed", opt_int(0, 2**32 - 1)),
        "realtime": ("realtime", opt_bool),
        "takeoff_height": ("takeoff_height_m", opt_float(positive=True)),
        "battery": ("battery_percent", opt_float(minimum=0.0, then=lambda pct: min(pct, 100.0))),
        **PLANT_URI_OPTIONS,
    },
    open=_open,
    summary="a simulated drone (the planner's own model, or ?plant=rotorpy), lockstep or ?realtime=1",
))
