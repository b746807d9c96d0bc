"""Platforms (DESIGN.md "Platforms"): one module per robot (`hexapod`, `tracked`) adds its plant
model, its drive and its sensors to a builder over the world (hexdrake.diagrams.world) and
returns a `Station`, the ports the exploration stages need. The exploration builder asks
`add_station` and never looks at which platform answered.
"""

import importlib
from dataclasses import dataclass, field

from hexdrake.scenarios import PLATFORMS, Scenario


@dataclass
class Station:
    """What a platform gives the stages."""

    platform: str  # hexapod | tracked
    fidelity: str  # dynamic | kinematic
    source: str  # the localization source
    velocity_command: object  # InputPort: [v, w] of the path follower
    X_WB_true: object  # OutputPort: the true body pose (RigidTransform)
    localization: object  # LeafSystem with `pose_estimate` (maybe a `velocity_command` input)
    map_input: object  # OutputPort feeding the mapper (depth image, or deskewed LIDAR cloud)
    map_input_name: str  # the mapper's input port it feeds
    mapper_system: type  # the mapper class for that input
    mapper_args: tuple  # its positional arguments after the MapParams
    terrain: object  # Heightfield of the world
    scene_graph: object  # SceneGraph (drawing, cameras)
    # Stage name -> the platform's systems timed in that stage (thesis Table 4), in order.
    stages: dict = field(default_factory=dict)
    parts: object = None  # the platform's own handles (HexapodStation, KinematicStation, ...)


def add_station(builder, scenario: Scenario, fidelity: str, source: str) -> Station:
    """The scenario's platform (robot.platform) on `builder`, with its sensors and localization
    for `source` at `fidelity`."""
    name = scenario.robot.platform
    if name not in PLATFORMS:
        raise ValueError(f"robot.platform must be one of {', '.join(PLATFORMS)}, got {name!r}")
    sources = PLATFORMS[name]["sources"]
    if source not in sources:
        raise ValueError(
            f"localization source {source!r} is not one of the {name} platform's: "
            f"{', '.join(sorted(sources))}"
        )
    module = importlib.import_module(f"hexdrake.diagrams.platforms.{name}")
    return module.add_station(builder, scenario, fidelity, source)
