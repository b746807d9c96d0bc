"""Registers a Heightfield on a MultibodyPlant's world body: rigid-hydroelastic collision meshes
(tiled, flat regions merged; the true surface, never a convex hull), textured illustration and
perception meshes (the worlds of thesis 5.4-5.6, seen by the simulated D435 and T265), and the
probe diagram of the terrain benchmark (hexdrake.runs.terrain_bench).

Contact: the robot's feet must be compliant-hydroelastic (two rigid geometries make no contact,
and under point contact a Mesh collides as its convex hull), see docs/terrain.md.
"""

from dataclasses import dataclass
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
    X_WG=None,
) -> TerrainMeshFiles:
    """Adds the terrain's geometry to `plant` (before plant.Finalize()) and returns the mesh files.

    One collision Mesh per tile (role proximity, rigid hydroelastic, Coulomb friction `friction`)
    and one textured Mesh of the whole terrain for the cameras (perception role; the OBJ's
    materials carry the textures) and its copy with the walls' textures toned for the viewers
    (illustration role). X_WG: the meshes' pose in the world (default identity; a roof is a
    heightfield turned upside down)."""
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
    X_WG = RigidTransform() if X_WG is None else X_WG  # tile vertices: world coordinates
    for k, col in enumerate(files.collision):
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
    for k, vis in enumerate(files.visual):
        inst = GeometryInstance(X_WG, Mesh(str(vis)), f"{name}_visual_{k}")
        # No diffuse colour: the OBJ's materials (one texture per surface kind) rule. The
        # cameras see these textures; viewers see the toned copy (files.illustration) if any.
        inst.set_perception_properties(PerceptionProperties())
        if not files.illustration:
            inst.set_illustration_properties(IllustrationProperties())
        plant.RegisterVisualGeometry(world, inst)
    for k, view in enumerate(files.illustration):
        inst = GeometryInstance(X_WG, Mesh(str(view)), f"{name}_view_{k}")
        inst.set_illustration_properties(IllustrationProperties())
        plant.RegisterVisualGeometry(world, inst)
    return files


@dataclass
class TerrainProbe:
    """A body on six sphere feet over a terrain, and a depth camera looking at it (the contact
    and render cost of a terrain without the robot: hexdrake.runs.terrain_bench)."""

    diagram: object  # pydrake Diagram
    plant: object  # MultibodyPlant
    body: object  # RigidBody, free
    camera: object  # RgbdSensor


PROBE_MASS = 2.75  # kg, the hexapod with its sensors (thesis 5.3)
PROBE_BODY = (0.18, 0.1, 0.05)  # m, box inertia of the body
PROBE_FEET_XY = 0.2, 0.15  # m, foot spread ahead / aside of the body centre
PROBE_FOOT_DROP = 0.1  # m, feet below the body centre


def build_terrain_probe(
    heightfield: Heightfield,
    X_WC,
    *,
    cache_dir: str | Path | None = None,
    time_step: float = 0.002,
    image_size: tuple[int, int] = (424, 240),
    fov_y_deg: float = 58.0,
) -> TerrainProbe:
    """The terrain on a discrete plant (as the station's: lagged SAP, hydroelastic with fallback),
    a free 2.75 kg body on six compliant-hydroelastic sphere feet like the robot's
    (models/make_hexapod.py: r 1 cm, hint 1.5 cm, 2 MPa), and a D435-like depth camera at X_WC."""
    import numpy as np
    from pydrake.geometry import (
        AddCompliantHydroelasticProperties,
        AddContactMaterial,
        ClippingRange,
        DepthRange,
        DepthRenderCamera,
        MakeRenderEngineVtk,
        ProximityProperties,
        RenderCameraCore,
        RenderEngineVtkParams,
        Sphere,
    )
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.sensors import CameraInfo, RgbdSensor

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=time_step,
            contact_model="hydroelastic_with_fallback",
            discrete_contact_approximation="lagged",
        ),
        builder,
    )
    add_terrain(plant, heightfield, cache_dir=cache_dir)
    body = plant.AddRigidBody("body", SpatialInertia.SolidBoxWithMass(PROBE_MASS, *PROBE_BODY))
    fx, fy = PROBE_FEET_XY
    for k, (sx, sy) in enumerate((sx, sy) for sx in (-1, 0, 1) for sy in (-1, 1)):
        props = ProximityProperties()
        AddCompliantHydroelasticProperties(0.015, 2e6, props)
        AddContactMaterial(dissipation=2.0, friction=CoulombFriction(0.8, 0.8), properties=props)
        plant.RegisterCollisionGeometry(
            body, RigidTransform([sx * fx, sy * fy, -PROBE_FOOT_DROP]), Sphere(0.01), f"foot{k}",
            props,
        )  # fmt: skip
    plant.Finalize()
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    w, h = image_size
    core = RenderCameraCore(
        "vtk", CameraInfo(w, h, np.deg2rad(fov_y_deg)), ClippingRange(0.1, 10), RigidTransform()
    )
    camera = builder.AddSystem(
        RgbdSensor(scene_graph.world_frame_id(), X_WC, DepthRenderCamera(core, DepthRange(0.1, 10)))
    )
    camera.set_name("depth_camera")
    builder.Connect(scene_graph.get_query_output_port(), camera.query_object_input_port())
    diagram = builder.Build()
    diagram.set_name("terrain_probe")
    return TerrainProbe(diagram, plant, body, camera)
