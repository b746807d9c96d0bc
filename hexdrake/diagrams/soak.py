"""The soak diagram (issue 16): the localization trial's scripted trail driver walks the kinematic
hexapod round and round one closed trail while the mapping stage runs as in an exploration
(tracking-camera localization, the RGB-D depth camera, ElevationMapperSystem with the SLAM back
end and the pose correction); hexdrake.runs.soak measures memory and update time over hours.

Exports `X_WB_true`, `pose_estimate` (corrected), `map`, `slam_stats` and `elevation_map`.
"""

from dataclasses import dataclass

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from hexdrake.diagrams.exploration import _add_kinematic_localization, exploration_bounds
from hexdrake.diagrams.kinematic import add_kinematic_station
from hexdrake.diagrams.localization_trial import TrailParams, teleoperation_script
from hexdrake.diagrams.sensors import add_rgbd_camera, frame_pose_in_body, rgbd_cameras
from hexdrake.scenarios import Scenario
from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem
from hexdrake.systems.pose_correction import PoseCorrectionSystem
from hexdrake.systems.stage_timing import timed


@dataclass
class SoakDiagram:
    diagram: Diagram
    mapper: ElevationMapperSystem
    lap_s: float  # s, one trail
    duration_s: float  # s, the whole script
    laps: int


def lap_duration(trail: TrailParams) -> float:
    """Seconds of one closed trail of the teleoperation script (legs, pauses, four turns)."""
    t, _ = teleoperation_script(1, trail)
    return float(t[-1] - 2.0)  # less the 1 s stand at the start and the 1 s stop at the end


def build_soak_diagram(scenario: Scenario, duration_s: float, trail: TrailParams | None = None,
                       source: str = "tracking") -> SoakDiagram:  # fmt: skip
    """Enough laps of `trail` to fill duration_s, from the scenario's start pose."""
    if source == "truth":
        raise ValueError("the soak needs a drifting source (the SLAM back end is off for truth)")
    trail = trail or TrailParams()
    lap_s = lap_duration(trail)
    laps = max(1, int(-(-(duration_s - 2.0) // lap_s)))
    builder = DiagramBuilder()
    station = add_kinematic_station(builder, scenario, None, renderer=True)
    X_WB_true = station.X_WB_true_output
    localization, camera, _, _ = _add_kinematic_localization(
        builder, station, scenario, source, X_WB_true
    )
    times, cmds = teleoperation_script(laps, trail)
    script = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times, cmds)))
    script.set_name("teleoperation")
    builder.Connect(script.get_output_port(), station.velocity_command_input)
    if localization.HasInputPort("velocity_command"):
        builder.Connect(script.get_output_port(), localization.GetInputPort("velocity_command"))
    if camera is None:
        camera = add_rgbd_camera(builder, station, scenario.sensors, None, "rgbd_map")
    _, depth_camera = rgbd_cameras(scenario.sensors)
    mapper = builder.AddSystem(
        timed(ElevationMapperSystem)(
            scenario.mapping,
            depth_camera.core().intrinsics(),
            frame_pose_in_body(station, "rgbd_optical"),
            period_s=scenario.planning.map_period_s,
            loop_closure=scenario.localization.loop_closure,
            bounds=exploration_bounds(scenario, station.terrain.extent),
        )
    )
    mapper.set_name("elevation_mapper")
    pose = localization.GetOutputPort("pose_estimate")
    builder.Connect(camera.depth_image_32F_output_port(), mapper.GetInputPort("depth_image"))
    builder.Connect(pose, mapper.GetInputPort("pose_estimate"))
    correction = builder.AddSystem(PoseCorrectionSystem())
    correction.set_name("pose_correction")
    builder.Connect(pose, correction.GetInputPort("pose_odometry"))
    builder.Connect(
        mapper.GetOutputPort("pose_correction"), correction.GetInputPort("pose_correction")
    )
    builder.ExportOutput(X_WB_true, "X_WB_true")
    builder.ExportOutput(correction.GetOutputPort("pose_estimate"), "pose_estimate")
    for name in ("map", "slam_stats", "elevation_map"):
        builder.ExportOutput(mapper.GetOutputPort(name), name)
    diagram = builder.Build()
    diagram.set_name(f"soak_{scenario.name}")
    return SoakDiagram(diagram, mapper, lap_s, float(times[-1]), laps)
