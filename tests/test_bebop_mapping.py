"""The pure input/telemetry mapping between the planner's frame and ARSDK3, the telemetry estimator and link URIs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bebop_bridge import arsdk
from bebop_bridge.arsdk import encode_frame
from bebop_bridge.bebop import CameraVelocityRepeater, DroneTelemetry
from bebop_bridge.link import LinkUriError, open_link, parse_link_uri
from bebop_bridge.mapping import (
    DroneSettings,
    Pcmd,
    Setting,
    camera_deg_to_rad,
    camera_rad_to_deg,
    camera_velocity_to_rates,
    inputs_to_camera_velocity,
    inputs_to_pcmd,
    ned_to_world_attitude,
    ned_to_world_velocity,
    pcmd_to_inputs,
    settings_from_vehicle,
    unwrap_near,
    world_to_ned_attitude,
    world_to_ned_velocity,
)
from bebop_bridge.session import SeqCounters, frame_for
from protocol.shot import Vehicle
from vehicle import model

VEHICLE = Vehicle()
S = settings_from_vehicle(VEHICLE)  # max tilt 12 deg, 1 m/s, 90 deg/s, camera 45 deg/s
TILT = math.radians(12.0)


def u_of(**kw: float) -> np.ndarray:
    u = np.zeros(model.NU)
    for name, value in kw.items():
        u[model.INPUT_NAMES.index(name)] = value
    return u


# ----------------------------------------------------------------------------- commands


def test_settings_from_vehicle() -> None:
    assert tuple(S.max_tilt_deg) == pytest.approx((12.0, 5.0, 30.0), abs=0.01)
    assert S.max_vertical_speed_mps == Setting(1.0, 0.5, 2.5)
    assert S.max_rotation_speed_dps.current == pytest.approx(90.0, abs=1e-3)
    assert S.camera_max_tilt_speed_dps == pytest.approx(45.0, abs=1e-3)
    assert DroneSettings.from_dict(S.as_dict()) == S


@pytest.mark.parametrize(
    ("u", "expected"),
    [
        (u_of(), Pcmd(0, 0, 0, 0, 0)),
        (u_of(pitch_cmd=TILT), Pcmd(1, 0, 100, 0, 0)),  # nose down = forward = +pitch
        (u_of(pitch_cmd=-TILT / 2), Pcmd(1, 0, -50, 0, 0)),
        (u_of(roll_cmd=TILT / 4), Pcmd(1, 25, 0, 0, 0)),  # bank right = +roll
        (u_of(vz=0.5), Pcmd(0, 0, 0, 0, 50)),  # up = +gaz
        (u_of(vz=-1.0), Pcmd(0, 0, 0, 0, -100)),
        (u_of(yaw_rate=math.radians(45)), Pcmd(0, 0, 0, -50, 0)),  # CCW in the planner = -yaw (PCMD + = CW)
        (u_of(yaw_rate=-math.radians(90)), Pcmd(0, 0, 0, 100, 0)),
        (u_of(pitch_cmd=3 * TILT, vz=-5.0, yaw_rate=10.0), Pcmd(1, 0, 100, -100, -100)),  # clamped
        (u_of(pitch_cmd=TILT * 0.004), Pcmd(0, 0, 0, 0, 0)),  # rounds to 0 %: flag 0
        ([np.nan, TILT, 0, 0, 0, 0], Pcmd(0, 0, 0, 0, 0)),  # non-finite: hover
    ],
)
def test_inputs_to_pcmd(u, expected: Pcmd) -> None:
    got = inputs_to_pcmd(u, S)
    assert got == expected
    assert all(isinstance(v, int) for v in got)


def test_pcmd_uses_the_drone_settings_not_the_planner_limits() -> None:
    s20 = DroneSettings(Setting(20.0, 5, 30), Setting(2.0, 0.5, 2.5), Setting(180.0, 10, 200), 45.0, 45.0)
    assert inputs_to_pcmd(u_of(pitch_cmd=math.radians(10.0), vz=1.0, yaw_rate=-math.pi / 2), s20) == Pcmd(1, 0, 50, 50, 50)


def test_golden_pcmd_frame_from_planner_inputs() -> None:
    """Forward at 20 % of max tilt and 50 % climb: the frame the bridge sends (NOACK buffer 10, seq 0)."""
    pcmd = inputs_to_pcmd(u_of(pitch_cmd=0.2 * TILT, vz=0.5), S)
    frame = frame_for(arsdk.pcmd(*pcmd), SeqCounters())
    assert encode_frame(frame).hex(" ") == "02 0a 00 14 00 00 00 01 00 02 00 01 00 14 00 32 00 00 00 00"


def test_golden_camera_velocity_frame_from_planner_inputs() -> None:
    """Camera up 10 deg/s and left 20 deg/s: Camera.Velocity tilt +10, pan -20 (pan + = right)."""
    tilt, pan = inputs_to_camera_velocity(u_of(tilt_rate=math.radians(10), pan_rate=math.radians(20)), S)
    assert (tilt, pan) == (10.0, -20.0)
    frame = frame_for(arsdk.camera_velocity(tilt, pan), SeqCounters())
    assert encode_frame(frame).hex(" ") == "02 0a 00 13 00 00 00 01 01 02 00 00 00 20 41 00 00 a0 c1"


def test_camera_velocity_clamps_and_stops_at_the_gimbal_limits() -> None:
    assert inputs_to_camera_velocity(u_of(tilt_rate=10.0, pan_rate=-10.0), S) == pytest.approx((45.0, 45.0), abs=1e-3)
    up = u_of(tilt_rate=0.3)
    assert inputs_to_camera_velocity(up, S, tilt_deg=17.0)[0] == 0.0  # at the top: no further up
    assert inputs_to_camera_velocity(-up, S, tilt_deg=17.0)[0] < 0  # but down is fine
    assert inputs_to_camera_velocity(-up, S, tilt_deg=-83.0)[0] == 0.0
    left = u_of(pan_rate=0.3)  # left = pan deg/s negative
    assert inputs_to_camera_velocity(left, S, pan_deg=-35.0)[1] == 0.0
    assert inputs_to_camera_velocity(left, S, pan_deg=35.0)[1] < 0
    assert inputs_to_camera_velocity([0, 0, 0, 0, np.nan, 1.0], S) == (0.0, 0.0)


def test_pcmd_round_trip_through_the_drone_side() -> None:
    u = u_of(vz=0.3, roll_cmd=-0.05, pitch_cmd=0.1, yaw_rate=0.7)
    vz, roll, pitch, yaw_rate = pcmd_to_inputs(inputs_to_pcmd(u, S), S)
    assert vz == pytest.approx(0.3, abs=0.01)
    assert roll == pytest.approx(-0.05, abs=TILT / 100)
    assert pitch == pytest.approx(0.1, abs=TILT / 100)
    assert yaw_rate == pytest.approx(0.7, abs=math.radians(0.9))
    # the drone ignores roll/pitch without the flag
    assert pcmd_to_inputs(Pcmd(0, 50, 50, 0, 0), S) == (0.0, 0.0, 0.0, 0.0)
    # i8 values beyond +-100 are clamped
    assert pcmd_to_inputs(Pcmd(1, 127, -128, 0, 0), S)[1:3] == pytest.approx((TILT, -TILT), abs=1e-4)


def test_camera_rates_round_trip() -> None:
    tilt_dps, pan_dps = inputs_to_camera_velocity(u_of(tilt_rate=-0.2, pan_rate=0.4), S)
    assert camera_velocity_to_rates(tilt_dps, pan_dps, S) == pytest.approx((-0.2, 0.4), abs=1e-3)
    assert camera_velocity_to_rates(math.nan, 1.0, S) == (0.0, 0.0)


# ----------------------------------------------------------------------------- telemetry frames


def test_ned_velocity_with_north_along_plus_x() -> None:
    assert ned_to_world_velocity(1.0, 0.0, 0.0) == pytest.approx((1.0, 0.0, 0.0))  # north = +x
    assert ned_to_world_velocity(0.0, 1.0, 0.0) == pytest.approx((0.0, -1.0, 0.0))  # east = -y
    assert ned_to_world_velocity(0.0, 0.0, 1.0) == pytest.approx((0.0, 0.0, -1.0))  # down = -z


def test_ned_velocity_with_a_rotated_north() -> None:
    # north points along planner +y
    assert ned_to_world_velocity(1.0, 0.0, 0.0, math.pi / 2) == pytest.approx((0.0, 1.0, 0.0))
    assert ned_to_world_velocity(0.0, 1.0, 0.0, math.pi / 2) == pytest.approx((1.0, 0.0, 0.0))


def test_ned_attitude() -> None:
    # NED yaw is clockwise from north: facing east = -90 deg in the planner
    assert ned_to_world_attitude(0.0, 0.0, math.pi / 2) == pytest.approx((0.0, 0.0, -math.pi / 2))
    # aerospace pitch > 0 = nose up; the planner's pitch > 0 = nose down
    assert ned_to_world_attitude(0.1, 0.2, 0.0) == pytest.approx((0.1, -0.2, 0.0))
    assert ned_to_world_attitude(0.0, 0.0, 0.0, north_yaw_rad=0.5)[2] == pytest.approx(0.5)


def test_camera_orientation_conversion() -> None:
    assert camera_deg_to_rad(-30.0, 10.0) == pytest.approx((math.radians(-30), math.radians(-10)))  # pan right = -pan
    assert camera_rad_to_deg(*camera_deg_to_rad(12.5, -20.0)) == pytest.approx((12.5, -20.0))


finite = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@given(finite, finite, finite, angle)
@settings(max_examples=100, deadline=None)
def test_velocity_conversions_are_inverse(vx: float, vy: float, vz: float, north: float) -> None:
    assert ned_to_world_velocity(*world_to_ned_velocity(vx, vy, vz, north), north) == pytest.approx((vx, vy, vz), abs=1e-9)


@given(angle, angle, angle, angle)
@settings(max_examples=100, deadline=None)
def test_attitude_conversions_are_inverse(roll: float, pitch: float, yaw: float, north: float) -> None:
    r, p, y = ned_to_world_attitude(*world_to_ned_attitude(roll, pitch, yaw, north), north)
    assert (r, p) == pytest.approx((roll, pitch))
    assert math.cos(y - yaw) == pytest.approx(1.0)


def test_unwrap_near_keeps_yaw_continuous() -> None:
    assert unwrap_near(-math.pi + 0.1, math.pi - 0.1) == pytest.approx(math.pi + 0.1)
    assert unwrap_near(0.2, 4 * math.pi) == pytest.approx(4 * math.pi + 0.2)


# ----------------------------------------------------------------------------- telemetry estimator


def test_telemetry_dead_reckons_position_from_speed_and_altitude() -> None:
    tel = DroneTelemetry()
    tel.apply(arsdk.AttitudeChanged(0.0, 0.0, 0.0), 0.0)
    tel.apply(arsdk.SpeedChanged(1.0, 0.0, 0.0), 0.0)  # 1 m/s north = +x
    tel.apply(arsdk.SpeedChanged(1.0, 0.0, 0.0), 1.0)
    tel.apply(arsdk.SpeedChanged(0.0, -2.0, 0.0), 2.0)  # west = +y (trapezoid: 1 m/s average over [1, 2])
    tel.apply(arsdk.AltitudeChanged(1.5), 2.0)
    x = tel.estimate(2.0)
    assert x[model.PX] == pytest.approx(1.5)
    assert x[model.PY] == pytest.approx(1.0)
    assert x[model.PZ] == pytest.approx(1.5)
    assert (x[model.VX], x[model.VY]) == pytest.approx((0.0, 2.0))
    # between events the position is extrapolated, at most 0.3 s
    assert tel.estimate(2.1)[model.PY] == pytest.approx(1.2)
    assert tel.estimate(9.0)[model.PY] == pytest.approx(1.6)


def test_telemetry_calibrates_heading_and_height_from_x0() -> None:
    x0 = model.hover_state((1.0, 2.0, 3.0), yaw=math.pi / 2)  # facing +y in the planner's world
    tel = DroneTelemetry(x0)
    tel.apply(arsdk.AttitudeChanged(0.0, 0.0, 0.3), 0.0)  # the compass reads 0.3 rad
    tel.apply(arsdk.AltitudeChanged(0.0), 0.0)  # the altimeter reads 0 on the stand
    x = tel.estimate(0.0)
    assert x[model.YAW] == pytest.approx(math.pi / 2)
    assert x[model.PZ] == pytest.approx(3.0)
    # moving along the drone's heading (NED: yaw 0.3 from north) is +y in the planner's world
    tel.apply(arsdk.SpeedChanged(math.cos(0.3), math.sin(0.3), 0.0), 0.0)
    assert (tel.estimate(0.0)[model.VX], tel.estimate(0.0)[model.VY]) == pytest.approx((0.0, 1.0), abs=1e-9)
    # turning clockwise on the compass is turning right (negative yaw) in the planner's world
    tel.apply(arsdk.AttitudeChanged(0.0, 0.0, 0.3 + 0.5), 0.1)
    assert tel.estimate(0.1)[model.YAW] == pytest.approx(math.pi / 2 - 0.5)


def test_telemetry_position_fix_rebases_dead_reckoning() -> None:
    tel = DroneTelemetry()
    tel.apply(arsdk.AttitudeChanged(0.0, 0.0, 0.0), 0.0)
    tel.apply(arsdk.SpeedChanged(1.0, 0.0, 0.0), 0.0)
    tel.apply(arsdk.AltitudeChanged(1.0), 0.0)
    tel.set_position_fix([5.0, 5.0, 2.0], 1.0)
    assert tel.estimate(1.0)[:3] == pytest.approx([5.0, 5.0, 2.0])
    tel.apply(arsdk.SpeedChanged(1.0, 0.0, 0.0), 1.5)
    tel.apply(arsdk.AltitudeChanged(1.5), 1.5)
    assert tel.estimate(1.5)[:3] == pytest.approx([5.5, 5.0, 2.5])
    with pytest.raises(ValueError):
        tel.set_position_fix([1.0, math.inf, 0.0], 2.0)


def test_telemetry_states_settings_and_garbage_values() -> None:
    tel = DroneTelemetry()
    assert tel.drone_settings(45.0) is None
    assert tel.missing_settings() == ["MaxTiltChanged", "MaxVerticalSpeedChanged", "MaxRotationSpeedChanged"]
    for ev in (arsdk.FlyingStateChanged(arsdk.FlyingState.HOVERING), arsdk.BatteryStateChanged(87),
               arsdk.AlertStateChanged(arsdk.AlertState.LOW_BATTERY), arsdk.MaxTiltChanged(20.0, 5.0, 30.0),
               arsdk.MaxVerticalSpeedChanged(1.5, 0.5, 2.5), arsdk.MaxRotationSpeedChanged(100.0, 10.0, 200.0),
               arsdk.CameraOrientationV2(-30.0, 10.0), arsdk.FlyingStateChanged(42)):
        tel.apply(ev, 0.0)
    assert tel.flying_state == "unknown(42)"
    assert tel.battery_percent == 87
    assert tel.alert == "low_battery"
    s = tel.drone_settings(45.0)
    assert s is not None and s.max_tilt_deg == Setting(20.0, 5.0, 30.0) and s.camera_max_pan_speed_dps == 45.0
    x = tel.estimate(0.0)
    assert (x[model.TILT], x[model.PAN]) == pytest.approx((math.radians(-30), math.radians(-10)))
    for bad in (arsdk.SpeedChanged(math.nan, 0, 0), arsdk.AttitudeChanged(math.inf, 0, 0), arsdk.AltitudeChanged(math.nan),
                arsdk.VelocityRange(-1.0, math.nan)):
        tel.apply(bad, 1.0)
    assert np.all(np.isfinite(tel.estimate(1.0)))
    assert tel.camera_speed_range_dps is None


def test_camera_velocity_repeater_sends_ten_zeros_after_motion() -> None:
    rep = CameraVelocityRepeater()
    assert rep.step(0.0, 0.0) is None  # never moved: nothing to send
    assert rep.step(5.0, 0.0) == (5.0, 0.0)
    assert rep.step(5.0, -1.0) == (5.0, -1.0)
    sent = [rep.step(0.0, 0.0) for _ in range(15)]
    assert sent[:10] == [(0.0, 0.0)] * 10
    assert sent[10:] == [None] * 5


# ----------------------------------------------------------------------------- URIs


@pytest.mark.parametrize(
    ("uri", "expected"),
    [
        ("fake://", ("fake", None, None, {})),
        ("fake://?noise=0.01&latency_ms=20&seed=1", ("fake", None, None, {"noise_std": 0.01, "latency_s": 0.02, "seed": 1})),
        ("fake://?realtime=1", ("fake", None, None, {"realtime": True})),
        ("bebop://192.168.42.1", ("bebop", "192.168.42.1", 44444, {})),
        ("bebop://localhost:5555?d2c_port=43210&link_timeout=2", ("bebop", "localhost", 5555, {"d2c_port": 43210, "link_timeout_s": 2.0})),
        ("bebop-emulator://?telemetry_hz=5", ("bebop-emulator", None, None, {"telemetry_hz": 5.0})),
    ],
)
def test_parse_link_uri(uri: str, expected: tuple) -> None:
    assert parse_link_uri(uri) == expected


@pytest.mark.parametrize(
    ("uri", "message"),
    [
        ("bebop", "not a link URI"),
        ("udp://1.2.3.4", "unknown link scheme"),
        ("bebop://", "needs a host"),
        ("bebop://host:99999", "out of range"),
        ("bebop://host:0", "1..65535"),
        ("fake://somewhere", "takes no host"),
        ("fake://?noise=lots", "not a number"),
        ("fake://?noise=-1", ">= 0"),
        ("fake://?colour=red", "unknown option 'colour'"),
        ("fake://?realtime=maybe", "must be 0 or 1"),
        ("bebop://h?d2c_port=70000", "between 0 and 65535"),
    ],
)
def test_bad_link_uris(uri: str, message: str) -> None:
    with pytest.raises(LinkUriError, match=message):
        parse_link_uri(uri)
    with pytest.raises(LinkUriError):
        open_link(uri, VEHICLE, dt_s=0.05)


def test_open_link_checks_dt_and_lets_keywords_override_the_uri() -> None:
    with pytest.raises(LinkUriError, match="dt_s"):
        open_link("fake://", VEHICLE, dt_s=0.0)
    link = open_link("fake://?seed=1&noise=0.5", VEHICLE, dt_s=0.05, noise_std=0.0)
    assert link.flight.twin.noise_std == 0.0  # type: ignore[attr-defined]
