"""The world a platform stands in (DESIGN.md "Platforms"): the scenario's terrain on the plant's
world body, built once whichever platform (or team) is added to it, with its roof if it has
one (issue 12: mines have roofs)."""

import math

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from hexdrake.diagrams.terrain import add_terrain
from hexdrake.scenarios import Scenario
from hexdrake.terrain.generators import make_terrain
from hexdrake.terrain.heightfield import Heightfield, Surface

CONTACT_APPROXIMATION = "lagged"  # SAP-family solver (PD servos need one; "lagged" is fastest)


def add_world(plant: MultibodyPlant, scenario: Scenario) -> Heightfield:
    """The scenario's terrain (and roof) on the world body; returns its Heightfield."""
    friction = float(scenario.terrain.friction)
    heightfield = make_terrain(scenario.terrain, scenario.base_dir)
    add_terrain(plant, heightfield, friction=friction)
    if heightfield.ceiling is not None:
        from pydrake.math import RigidTransform, RollPitchYaw

        add_terrain(plant, roof_heightfield(heightfield), friction=friction, name="roof",
                    X_WG=RigidTransform(RollPitchYaw(math.pi, 0.0, 0.0), np.zeros(3)))  # fmt: skip
    return heightfield


def roof_heightfield(hf: Heightfield) -> Heightfield:
    """The roof as a heightfield turned upside down: placed in the world by a half turn about x
    ((x, y, z) -> (x, -y, -z)), its surface is the roof's underside, ceiling[i, j] over sample
    (i, j), and its solid lies above. Open-sky samples get a lid at the highest roof (or the
    floor there, if higher): the LIDAR sees the grid, with its NaN, not these meshes."""
    c = hf.ceiling
    top = float(np.nanmax(c)) if np.isfinite(c).any() else float(hf.heights.max()) + 1.0
    filled = np.where(np.isfinite(c), c, np.maximum(hf.heights, top))
    nj = c.shape[1]
    origin = np.array([hf.origin[0], -(hf.origin[1] + nj * hf.resolution)])
    surface = np.full(c.shape, Surface.ROCK, dtype=np.uint8)
    return Heightfield(-filled[:, ::-1], hf.resolution, origin, surface, None, hf.mesh_params)


def dynamic_plant_config(scenario: Scenario):
    """The discrete contact plant's config of every platform (and of a team's one plant):
    simulation.time_step (positive), the SAP-family contact approximation, hydroelastic contact
    with point contact as fallback."""
    from pydrake.multibody.plant import MultibodyPlantConfig

    if scenario.simulation.time_step <= 0:
        raise ValueError(
            "the dynamic fidelity needs a discrete plant: simulation.time_step must be "
            f"positive, got {scenario.simulation.time_step}"
        )
    return MultibodyPlantConfig(
        time_step=scenario.simulation.time_step,
        discrete_contact_approximation=CONTACT_APPROXIMATION,
        contact_model="hydroelastic_with_fallback",
    )
