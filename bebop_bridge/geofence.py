"""The drone's own flight limits (its geofence) against the shot's flight volume: a shot the firmware would clip is refused.

A Bebop 2 keeps itself under ``MaxAltitude`` (m above its take-off point) and, when
``NoFlyOverMaxDistance`` is 1, within ``MaxDistance`` (m horizontally from home); it reports them
in its settings (``ardrone3.PilotingSettingsState`` MaxAltitudeChanged, MaxDistanceChanged,
NoFlyOverMaxDistanceChanged). The firmware clips the controller's commands at these limits
without saying so, so a planner flying a rail beyond them would silently leave its plan. Every
rail (the shot's, an event's, an operator's) stays inside the shot's flight volume
(``Shot.flight_volume()``, the ``[bounds]`` box), so the whole box is checked.

Home is the take-off point in the planner's frame: the drone's horizontal position at connection
(skyrail takes off vertically where the drone stands, ``skyrail pilot --takeoff``) and the height
of its altimeter's zero. A drone that took off elsewhere and was flown to its start has a home
this cannot know. Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from bebop_bridge.mapping import Setting

__all__ = ["DEFAULT_GEOFENCE", "Geofence", "geofence_violations"]

TOLERANCE_M = 1e-3
"""Float32 settings: differences below this are rounding."""


@dataclass(frozen=True, slots=True)
class Geofence:
    """The drone's limits as reported: max altitude and max distance (m, ``Setting(current, min, max)``), and whether
    the distance is enforced (NoFlyOverMaxDistance)."""

    max_altitude_m: Setting
    max_distance_m: Setting
    distance_enforced: bool


DEFAULT_GEOFENCE = Geofence(Setting(150.0, 0.5, 150.0), Setting(2000.0, 10.0, 2000.0), False)
"""The emulator's default: a fence no studio shot reaches (not a claim about a Bebop 2's factory settings)."""


def geofence_violations(fence: Geofence, volume: tuple[Sequence[float], Sequence[float]],
                        home: Sequence[float]) -> list[str]:
    """Why the flight volume ``(lo, hi)`` leaves the fence seen from `home` (x, y, z in the planner's frame), or []."""
    (lo, hi), (hx, hy, hz) = volume, home
    out = []
    top = float(hi[2]) - float(hz)
    if top > fence.max_altitude_m.current + TOLERANCE_M:
        out.append(f"the shot's flight volume reaches {top:.2f} m above the take-off point, above the drone's "
                   f"MaxAltitude {fence.max_altitude_m.current:.2f} m (the firmware would clip the climb unnoticed)")
    if fence.distance_enforced:
        dx = max(abs(float(lo[0]) - hx), abs(float(hi[0]) - hx))
        dy = max(abs(float(lo[1]) - hy), abs(float(hi[1]) - hy))
        far = math.hypot(dx, dy)
        if far > fence.max_distance_m.current + TOLERANCE_M:
            out.append(f"the shot's flight volume reaches {far:.2f} m from home, beyond the drone's MaxDistance "
                       f"{fence.max_distance_m.current:.2f} m with NoFlyOverMaxDistance on (the firmware would stop "
                       "the drone at the fence unnoticed)")
    return out


def refusal(fence: Geofence | None, volume: tuple[Sequence[float], Sequence[float]], home: Sequence[float],
            uri: str) -> str | None:
    """One line refusing the shot on the drone at `uri`, or None if it fits (or the drone reported no fence)."""
    if fence is None:
        return None
    why = geofence_violations(fence, volume, home)
    if not why:
        return None
    return (f"{uri}: refusing the shot: {'; '.join(why)}; narrow the shot's [bounds] or raise the drone's limits "
            "(e.g. with FreeFlight)")
