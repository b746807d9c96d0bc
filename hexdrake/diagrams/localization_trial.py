"""The thesis's localization experiment (5.4, Table 6) as a Drake diagram
(hexdrake.runs.localization_trial runs it).

The hexapod is teleoperated by a script of velocity commands around closed rectangular trails
(straight legs, turns on the spot at the corners) over the scenario's terrain (flat floor partly
covered by irregular wooden blocks), several trails without reset. The reference localization,
the visual odometry (`vo`), its fusion with the IMU (`vo_fused`) and the tracking camera
(`tracking`) all run at once; their trajectories are recorded as the TUM files of the trial.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from hexdrake.diagrams.hexapod import add_hexapod_station
from hexdrake.diagrams.sensors import add_localization, add_localization_sensors
from hexdrake.scenarios import Scenario

TRIAL_SOURCES = ("vo", "vo_fused", "tracking")


@dataclass
class TrailParams:
    """One closed trail: a length x width rectangle walked counter-clockwise (thesis Fig. 30b)."""

    length: float = 1.2  # m, first and third leg (along the start heading)
    width: float = 0.8  # m, second and fourth leg
    speed: float = 0.1  # m/s, teleoperated walking speed of the thesis's hexapod (5.3)
    turn_rate: float = 0.3  # rad/s, turns on the spot at the corners
    pause: float = 0.5  # s, standing still between a leg and a turn


def teleoperation_script(n_trails: int, trail: TrailParams) -> tuple[np.ndarray, np.ndarray]:
    """Times (K,) and commands (2, K) [v, w] of n_trails closed trails, zero-order hold.

    Ends with a short stop. The commanded path is closed; the walked one is only nearly so.
    """
    if n_trails < 1:
        raise ValueError(f"a trial needs at least one trail, got {n_trails}")
    if not all(
        np.isfinite(v) and v > 0 for v in (trail.length, trail.width, trail.speed, trail.turn_rate)
    ):
        raise ValueError(
            f"trail length, width, speed and turn_rate must be positive and finite: {trail}"
        )
    t, times, cmds = 0.0, [], []

    def seg(duration, v, w):
        nonlocal t
        times.append(t)
        cmds.append((v, w))
        t += duration

    seg(1.0, 0.0, 0.0)  # stand still first
    for _ in range(n_trails):
        for leg in (trail.length, trail.width, trail.length, trail.width):
            seg(leg / trail.speed, trail.speed, 0.0)
            seg(trail.pause, 0.0, 0.0)
            seg((np.pi / 2) / trail.turn_rate, 0.0, trail.turn_rate)
            seg(trail.pause, 0.0, 0.0)
    seg(1.0, 0.0, 0.0)
    times.append(t)
    cmds.append((0.0, 0.0))
    return np.array(times), np.array(cmds).T


def build_localization_trial(scenario: Scenario, n_trails: int, trail: TrailParams,
                             meshcat=None):  # fmt: skip
    """(diagram, handles) of the trial: station, sensors, a LocalizationSystem per source."""
    builder = DiagramBuilder()
    station = add_hexapod_station(builder, scenario, meshcat, renderer=True)
    sensors = add_localization_sensors(builder, station, scenario)
    times, cmds = teleoperation_script(n_trails, trail)
    script = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times, cmds)))
    script.set_name("teleoperation")
    builder.Connect(script.get_output_port(), station.gait.GetInputPort("velocity_command"))
    locs = {}
    for source in TRIAL_SOURCES:
        loc = add_localization(builder, station, scenario, sensors, source)
        builder.Connect(script.get_output_port(), loc.GetInputPort("velocity_command"))
        locs[source] = loc
    diagram = builder.Build()
    diagram.set_name("localization_trial")
    return diagram, dict(station=station, sensors=sensors, locs=locs, duration=float(times[-1]))
