"""The DroneLink contract, run over every link: fake:// (lockstep) and bebop:// against an in-process emulator on loopback."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from bebop_bridge.emulator import BebopEmulator
from bebop_bridge.link import DroneLink, LinkError, LinkState, open_link
from protocol.shot import Vehicle
from vehicle import model

VEHICLE = Vehicle()
DT = 0.05
TAKEOFF_M = 0.3
KINDS = ["fake", "bebop"]

LinkFactory = Callable[..., DroneLink]
_EMULATOR_OF: dict[int, BebopEmulator] = {}


def truth(link: DroneLink) -> np.ndarray | None:
    """The simulated true state behind a link: the fake's twin, or the emulator a bebop:// link talks to."""
    emu = _EMULATOR_OF.get(id(link))
    return emu.true_state if emu is not None else link.true_state()


@pytest.fixture(params=KINDS)
def make_link(request: pytest.FixtureRequest) -> Iterator[LinkFactory]:
    """``make_link(x0=None, connect=True)``: a link of this kind (its emulator started if needed), closed afterwards."""
    made: list[DroneLink] = []
    emulators: list[BebopEmulator] = []

    def factory(x0=None, connect: bool = True) -> DroneLink:
        if request.param == "bebop":
            emu = BebopEmulator(VEHICLE, x0, takeoff_height_m=TAKEOFF_M).start()
            emulators.append(emu)
            link = open_link(f"bebop://127.0.0.1:{emu.port}", VEHICLE, dt_s=DT, x0=x0)
            assert link.true_state() is None  # a real drone's link knows no truth
            _EMULATOR_OF[id(link)] = emu
        else:
            link = open_link(f"fake://?takeoff_height={TAKEOFF_M}", VEHICLE, dt_s=DT, x0=x0)
        made.append(link)
        if connect:
            link.connect(5.0)
        return link

    yield factory
    for link in made:
        link.close()
        _EMULATOR_OF.pop(id(link), None)
    for emu in emulators:
        emu.stop()


def fly(link: DroneLink, u, seconds: float) -> LinkState:
    """Send ``u`` every 50 ms of link time for ``seconds``; return the state at the end."""
    t_end = link.state().t + seconds
    while True:
        link.send_inputs(u)
        s = link.state()
        if s.t >= t_end - 1e-9:
            return s
        link.wait(min(0.05, t_end - s.t))


def u_of(**kw: float) -> np.ndarray:
    u = np.zeros(model.NU)
    for name, value in kw.items():
        u[model.INPUT_NAMES.index(name)] = value
    return u


def settle(link: DroneLink, seconds: float = 0.25) -> LinkState:
    return fly(link, np.zeros(model.NU), seconds)


# ----------------------------------------------------------------------------- lifecycle


def test_state_before_connect_and_commands_refused(make_link: LinkFactory) -> None:
    link = make_link(connect=False)
    s = link.state()
    assert isinstance(s, LinkState)
    assert s.link_ok is False
    assert s.x.shape == (model.NX,)
    with pytest.raises(LinkError, match="not connected"):
        link.send_inputs(np.zeros(model.NU))
    with pytest.raises(LinkError, match="not connected"):
        link.takeoff(1.0)


def test_connect_reports_landed_battery_and_settings(make_link: LinkFactory) -> None:
    link = make_link()
    link.connect(1.0)  # idempotent
    s = link.state()
    assert s.link_ok is True
    assert s.flying_state == "landed"
    assert not s.airborne
    assert isinstance(s.battery_percent, int) and 0 <= s.battery_percent <= 100
    assert np.allclose(s.x, 0.0, atol=1e-6)
    for key in ("max_tilt_deg", "max_vertical_speed_mps", "max_rotation_speed_dps",
                "camera_max_tilt_speed_dps", "camera_max_pan_speed_dps"):
        cur, lo, hi = s.settings[key]
        assert lo <= cur <= hi, key
    assert s.settings["max_tilt_deg"].current == pytest.approx(math.degrees(VEHICLE.max_tilt), abs=1e-3)
    assert s.settings["max_vertical_speed_mps"].current == pytest.approx(VEHICLE.max_vz, abs=1e-4)
    assert s.settings["max_rotation_speed_dps"].current == pytest.approx(math.degrees(VEHICLE.max_yaw_rate), abs=1e-3)


def test_state_is_frozen(make_link: LinkFactory) -> None:
    s = make_link().state()
    with pytest.raises(AttributeError):
        s.flying_state = "flying"  # type: ignore[misc]
    with pytest.raises(ValueError):
        s.x[0] = 1.0
    with pytest.raises(TypeError):
        s.settings["max_tilt_deg"] = None  # type: ignore[index]


def test_close_is_idempotent_and_ends_the_link(make_link: LinkFactory) -> None:
    link = make_link()
    link.close()
    link.close()
    assert link.state().link_ok is False
    with pytest.raises(LinkError, match="closed"):
        link.send_inputs(np.zeros(model.NU))
    with pytest.raises(LinkError):
        link.connect(1.0)


def test_context_manager_connects_and_closes(make_link: LinkFactory) -> None:
    link = make_link(connect=False)
    with link as same:
        assert same is link
        assert link.state().link_ok
    assert not link.state().link_ok


# ----------------------------------------------------------------------------- flying states


def test_takeoff_hover_land(make_link: LinkFactory) -> None:
    link = make_link()
    link.takeoff(5.0)
    s = link.state()
    assert s.airborne
    assert s.position[2] == pytest.approx(TAKEOFF_M, abs=0.1)
    link.takeoff(1.0)  # already in the air: returns at once
    link.hover()
    s = settle(link, 0.3)
    assert s.airborne
    link.land(5.0)
    s = link.state()
    assert s.flying_state == "landed"
    assert s.position[2] == pytest.approx(0.0, abs=0.05)
    link.land(1.0)  # already landed: returns at once


def test_takeoff_not_confirmed_in_time_raises_clearly(make_link: LinkFactory) -> None:
    link = make_link()
    with pytest.raises(LinkError, match=r"takeoff not confirmed within 0\.05 s \(flying state: (takingoff|landed)\)"):
        link.takeoff(0.05)
    link.takeoff(5.0)  # the take-off carries on and is confirmed later
    assert link.state().airborne


def test_emergency_cuts_the_motors(make_link: LinkFactory) -> None:
    link = make_link()
    link.takeoff(5.0)
    link.emergency(3.0)
    assert link.state().flying_state in ("emergency", "landed")
    link.wait(0.5)  # the drone falls 0.3 m
    s = link.state()
    assert s.flying_state == "landed"
    assert s.position[2] == pytest.approx(0.0, abs=0.05)


def test_inputs_move_the_drone_only_in_the_air(make_link: LinkFactory) -> None:
    link = make_link()
    s = fly(link, u_of(pitch_cmd=0.2, vz=0.5), 0.3)
    assert s.flying_state == "landed"
    assert np.allclose(s.position, 0.0, atol=1e-6)


# ----------------------------------------------------------------------------- signs


@pytest.mark.slow
def test_signs_of_every_input_in_the_planner_frame(make_link: LinkFactory) -> None:
    """Forward pitch -> +x, right roll -> -y, vz -> +z, + yaw rate -> CCW, + tilt rate -> up, + pan rate -> left (yaw 0)."""
    link = make_link()
    link.takeoff(5.0)
    tilt = VEHICLE.max_tilt

    def now(s: LinkState) -> np.ndarray:
        """The reported state with its position flown on over its age (a Bebop's report is up to 200 ms old)."""
        x = s.x.copy()
        x[model.PX:model.PY + 1] += s.x[model.VX:model.VY + 1] * s.age_s
        return x

    def delta(u: np.ndarray, seconds: float = 0.35) -> tuple[np.ndarray, np.ndarray | None]:
        before, true_before = now(link.state()), truth(link)
        after = now(fly(link, u, seconds))
        true_after = truth(link)
        settle(link, 0.1)
        return after - before, (None if true_before is None else true_after - true_before)

    checks = [
        (u_of(pitch_cmd=tilt), model.PX, +1),
        (u_of(roll_cmd=tilt), model.PY, -1),
        (u_of(vz=0.6), model.PZ, +1),
        (u_of(yaw_rate=0.8), model.YAW, +1),
        (u_of(tilt_rate=-0.5), model.TILT, -1),
        (u_of(tilt_rate=0.5), model.TILT, +1),
        (u_of(pan_rate=0.5), model.PAN, +1),
    ]
    for u, index, sign in checks:
        d_est, d_true = delta(u)
        name = model.STATE_NAMES[index]
        assert sign * d_est[index] > 0.01, (name, d_est)
        if d_true is not None:
            assert sign * d_true[index] > 0.01, (name, d_true)


def test_forward_is_the_drone_heading(make_link: LinkFactory) -> None:
    """Started with yaw = 90 deg (facing +y), a forward pitch moves the drone +y in the planner's world."""
    x0 = model.hover_state((1.0, 2.0, 0.0), yaw=math.pi / 2)
    link = make_link(x0=x0)
    s0 = link.state()
    assert s0.x[model.YAW] == pytest.approx(math.pi / 2, abs=1e-3)
    assert s0.position == pytest.approx([1.0, 2.0, 0.0], abs=1e-3)
    link.takeoff(5.0)
    start = link.state().position.copy()
    s = fly(link, u_of(pitch_cmd=VEHICLE.max_tilt), 0.5)
    d = s.position - start
    assert d[1] > 0.04
    assert abs(d[0]) < 0.3 * d[1]
    true = truth(link)
    if true is not None:
        assert true[model.PY] - start[1] > 0.04
        # the dead-reckoned estimate follows the true motion
        assert s.position[:2] == pytest.approx(true[:2], abs=0.05)


def test_airborne_start_hovers_without_takeoff(make_link: LinkFactory) -> None:
    link = make_link(x0=model.hover_state((0.0, 0.0, 2.0)))
    s = link.state()
    assert s.airborne
    assert s.position[2] == pytest.approx(2.0, abs=1e-3)
    s = fly(link, u_of(vz=0.5), 0.3)
    assert s.position[2] > 2.05


# ----------------------------------------------------------------------------- safety


def test_non_finite_inputs_mean_hover(make_link: LinkFactory) -> None:
    link = make_link()
    link.takeoff(5.0)
    p0 = link.state().position.copy()
    s = fly(link, [np.nan, 0.2, 0.2, np.inf, 0.0, 0.0], 0.3)
    assert s.airborne
    assert s.position == pytest.approx(p0, abs=0.02)
    with pytest.raises(ValueError):
        link.send_inputs(np.zeros(3))


def test_stale_inputs_become_hover(make_link: LinkFactory) -> None:
    link = make_link()
    link.takeoff(5.0)
    s = fly(link, u_of(pitch_cmd=VEHICLE.max_tilt), 0.35)
    assert not s.inputs_stale
    assert s.x[model.PITCH] > 0.1
    link.wait(0.75)  # no input for 0.75 s: the watchdog hovers after 0.2 s
    s = link.state()
    assert s.inputs_stale
    # the attitude then settles back to level (first-order lag of ~0.23 s, telemetry at its own
    # rate): allow a bounded extra second for that on a loaded machine
    for _ in range(4):
        if abs(s.x[model.PITCH]) < 0.03:
            break
        link.wait(0.25)
        s = link.state()
        assert s.inputs_stale
    assert abs(s.x[model.PITCH]) < 0.03


def test_position_fix_is_accepted_and_checked(make_link: LinkFactory) -> None:
    link = make_link()
    link.set_position_fix([0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        link.set_position_fix([0.0, np.nan, 0.0])
    with pytest.raises(ValueError):
        link.set_position_fix([1.0, 2.0])
    assert np.all(np.isfinite(link.state().x))
