"""The shot's records are what the planner and the vehicle read: each assigned to its structural type.

The planner core and the vehicle may not import the shot schema, so they are typed against
:mod:`agent.mpcc.spec` and :mod:`vehicle.spec`. This module is in mypy's list (``pyproject.toml``, run by
``tests/test_layers.py``): the assignments below fail the type check when a field the planner reads is renamed
or retyped in :mod:`protocol.shot_schema`; the test checks the same at run time by name.
"""

from __future__ import annotations

import pytest

from agent.mpcc.spec import DroneSpec, FramingSpec, ObstacleSpec, SolverSpec, WeightsSpec
from protocol.shot_schema import Camera, Drone, Framing, Obstacle, SolverSettings, Vehicle, Weights
from vehicle.spec import CameraSpec, VehicleSpec

FRAMING = Framing(subject="actor")
DRONE = Drone(name="a", start=(0.0, 0.0, 2.0), rail=[(0.0, 0.0, 2.0), (5.0, 0.0, 2.0)], framing=[FRAMING])
OBSTACLE = Obstacle(center=(1.0, 2.0, 0.0), radii=(0.5, 0.5, 3.0))

# the static check: mypy fails here if a record lacks an attribute of its spec (or has it of another type)
camera: CameraSpec = Camera()
vehicle: VehicleSpec = Vehicle()
framing: FramingSpec = FRAMING
drone: DroneSpec = DRONE
obstacle: ObstacleSpec = OBSTACLE
weights: WeightsSpec = Weights()
solver: SolverSpec = SolverSettings()


@pytest.mark.parametrize(("record", "spec"), [
    (camera, CameraSpec), (vehicle, VehicleSpec), (framing, FramingSpec), (drone, DroneSpec),
    (obstacle, ObstacleSpec), (weights, WeightsSpec), (solver, SolverSpec),
], ids=["camera", "vehicle", "framing", "drone", "obstacle", "weights", "solver"])
def test_a_shot_record_has_every_attribute_its_spec_reads(record: object, spec: type) -> None:
    assert isinstance(record, spec)


def test_a_record_without_an_attribute_of_the_spec_does_not_fit() -> None:
    """The run-time check can fail: a camera without its principal point is no camera."""

    class Partial:
        width, height, fx, fy = 856, 480, 537.3, 527.0

    assert not isinstance(Partial(), CameraSpec)
