"""The world a platform stands in (DESIGN.md "Platforms"): the scenario's terrain on the plant's
world body, built once whichever platform (or team) is added to it."""

from pydrake.multibody.plant import MultibodyPlant

from hexdrake.diagrams.terrain import add_terrain
from hexdrake.scenarios import Scenario
from hexdrake.terrain.generators import make_terrain
from hexdrake.terrain.heightfield import Heightfield


def add_world(plant: MultibodyPlant, scenario: Scenario) -> Heightfield:
    """The scenario's terrain on the world body; returns its Heightfield."""
    friction = float(scenario.terrain.friction)
    heightfield = make_terrain(scenario.terrain, scenario.base_dir)
    add_terrain(plant, heightfield, friction=friction)
    return heightfield
