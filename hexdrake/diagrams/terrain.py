"""Registers a Heightfield on a MultibodyPlant's world body: rigid-hydroelastic collision meshes
(tiled, flat regions merged; the true surface, never a convex hull), textured illustration and
perception meshes (the worlds of thesis 5.4-5.6, seen by the simulated D435 and T265).

Contact: the robot's feet must be compliant-hydroelastic (two rigid geometries make no contact,
and under point contact a Mesh collides as its convex hull), see docs/terrain.md.
"""

from pathlib import Path

from hexdrake.terrain.heightfield import Heightfield
from hexdrake.terrain.mesh import MeshParams, TerrainMeshFiles, export_terrain

# Point-contact fallback values (used only for pairs that cannot make hydroelastic contact).
POINT_STIFFNESS = 1.0e5  # N/m
HUNT_CROSSLEY_DISSIPATION = 1.0  # s/m


def add_terrain(
    plant,
    heightfield: Heightfield,
    *,
    cache_dir: str | Path | None = None,
    friction: float = 0.8,
    params: MeshParams | None = None,
    name: str = "terrain",
) -> TerrainMeshFiles:
    """Adds the terrain's geometry to `plant` (before plant.Finalize()) and returns the mesh files.

    One collision Mesh per tile (role proximity, rigid hydroelastic, Coulomb friction `friction`)
    and one textured Mesh per tile with illustration and perception roles (the OBJ's materials
    carry the textures)."""
    from pydrake.geometry import (
        AddContactMaterial,
        AddRigidHydroelasticProperties,
        GeometryInstance,
        IllustrationProperties,
        Mesh,
        PerceptionProperties,
        ProximityProperties,
    )
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import CoulombFriction

    if plant.is_finalized():
        raise ValueError("add_terrain must be called before plant.Finalize()")
    if not friction > 0:
        raise ValueError(f"terrain friction must be positive, got {friction}")
    files = export_terrain(heightfield, cache_dir, params)
    world = plant.world_body()
    X_WG = RigidTransform()  # the tile vertices are in world coordinates
    for k, (vis, col) in enumerate(zip(files.visual, files.collision, strict=True)):
        props = ProximityProperties()
        # A Mesh is never tessellated for rigid hydroelastics: no resolution hint; the
        # hydroelastic modulus of a rigid geometry is infinite by definition.
        AddRigidHydroelasticProperties(props)
        AddContactMaterial(
            dissipation=HUNT_CROSSLEY_DISSIPATION,
            point_stiffness=POINT_STIFFNESS,
            friction=CoulombFriction(friction, friction),
            properties=props,
        )
        plant.RegisterCollisionGeometry(world, X_WG, Mesh(str(col)), f"{name}_collision_{k}", props)
        inst = GeometryInstance(X_WG, Mesh(str(vis)), f"{name}_visual_{k}")
        # No diffuse colour: the OBJ's materials (one texture per surface kind) rule.
        inst.set_illustration_properties(IllustrationProperties())
        inst.set_perception_properties(PerceptionProperties())
        plant.RegisterVisualGeometry(world, inst)
    return files
