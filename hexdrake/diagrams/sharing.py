"""Map sharing in the exploration diagram (issue 13): MapSharingSystem on the mapper's
`elevation_map`, LcmPublisherSystems for `<robot>/map`, `/pose`, `/path`, `/status` and an
LcmQueueReceiver for `<robot>/command`, all on one DrakeLcm (normally "memq://", inside the
process: hexdrake.runs.sharing logs it and bridges it to ZeroMQ). The explorer takes the
operator's requests on its `operator_command` input."""

from dataclasses import dataclass

from pydrake.systems.lcm import LcmPublisherSystem

from hexdrake.messages import channel, map_update_t, path_t, pose_t, status_t
from hexdrake.sharing import SharingParams
from hexdrake.systems.lcm_queue_receiver import LcmQueueReceiver
from hexdrake.systems.map_sharing_system import MapSharingSystem


@dataclass
class SharingParts:
    lcm: object  # DrakeLcm
    robot: str
    params: SharingParams
    system: MapSharingSystem
    commands: LcmQueueReceiver


def add_sharing(builder, lcm, robot: str, params: SharingParams, scenario, mapper, explorer, pose):
    """Adds the sharing systems; returns SharingParts. `pose` is the pose estimate port."""
    params.validate()
    m = scenario.mapping
    system = builder.AddSystem(MapSharingSystem(params, m.resolution, m.tile_cells))
    system.set_name("map_sharing")
    commands = builder.AddSystem(
        LcmQueueReceiver(lcm, channel(robot, "command"), "command", period_s=0.1)
    )
    commands.set_name("command_receiver")
    builder.Connect(mapper.GetOutputPort("elevation_map"), system.GetInputPort("elevation_map"))
    builder.Connect(pose, system.GetInputPort("pose_estimate"))
    builder.Connect(explorer.GetOutputPort("path"), system.GetInputPort("path"))
    builder.Connect(explorer.GetOutputPort("goal"), system.GetInputPort("goal"))
    builder.Connect(explorer.GetOutputPort("status"), system.GetInputPort("exploration_status"))
    builder.Connect(commands.GetOutputPort("messages"), system.GetInputPort("commands"))
    builder.Connect(
        commands.GetOutputPort("operator_requests"), explorer.GetInputPort("operator_command")
    )
    for suffix, port, lcm_type, period in (
        ("map", "map_update", map_update_t, params.map_period_s),
        ("pose", "pose_message", pose_t, params.pose_period_s),
        ("path", "path_message", path_t, params.status_period_s),
        ("status", "status_message", status_t, params.status_period_s),
    ):
        # 1 ms after the sharing system's update, so each publish sends the update just made
        pub = builder.AddSystem(
            LcmPublisherSystem.Make(
                channel(robot, suffix), lcm_type, lcm, publish_period=period, publish_offset=1e-3
            )
        )
        pub.set_name(f"publish_{suffix}")
        builder.Connect(system.GetOutputPort(port), pub.get_input_port())
    return SharingParts(lcm, robot, params, system, commands)
