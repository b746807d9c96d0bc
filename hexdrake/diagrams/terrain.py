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
    and one textured Mesh of the whole terrain with illustration and perception roles (the OBJ's
    materials carry the textures)."""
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
        # No diffuse colour: the OBJ's materials (one texture per surface kind) rule.
        inst.set_illustration_properties(IllustrationProperties())
        inst.set_perception_properties(PerceptionProperties())
        plant.RegisterVisualGeometry(world, inst)
    return files


def benchmark(
    kinds=("flat", "blocks", "corridor", "chimney", "yard", "tunnel"),
    size=8.0,
    sim_time=2.0,
    cache_dir=None,
) -> list[dict]:
    """Per terrain kind: generation and mesh export time (cold and cached), triangle counts, the
    real-time factor of a 2.75 kg body dropped onto six compliant-hydroelastic sphere feet at the
    start hint (1 m ahead on blocks; the contact cost the walking simulation pays, without the robot), and one 424 x 240 depth render.
    The six textures are generated first (textures_s, once per machine in normal use)."""
    import tempfile
    import time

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
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.sensors import CameraInfo, RgbdSensor

    from hexdrake.terrain.config import TerrainConfig
    from hexdrake.terrain.generators import make_terrain
    from hexdrake.terrain.heightfield import Surface
    from hexdrake.terrain.textures import texture_png

    rows = []
    cache = Path(cache_dir) if cache_dir else Path(tempfile.mkdtemp(prefix="hexdrake-bench-"))
    t0 = time.perf_counter()
    for surface in Surface:  # generated once per machine (cached), kept out of the export times
        texture_png(surface, TerrainConfig().mesh.texture_px, cache / "textures")
    textures_s = time.perf_counter() - t0
    for kind in kinds:
        cfg = TerrainConfig(kind=kind, size=[size, size], seed=0)
        t0 = time.perf_counter()
        hf = make_terrain(cfg)
        t1 = time.perf_counter()
        files = export_terrain(hf, cache)
        t2 = time.perf_counter()
        export_terrain(hf, cache)
        t3 = time.perf_counter()
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlant(
            MultibodyPlantConfig(
                time_step=0.002,
                contact_model="hydroelastic_with_fallback",
                discrete_contact_approximation="lagged",
            ),
            builder,
        )
        add_terrain(plant, hf, cache_dir=cache)
        body = plant.AddRigidBody("body", SpatialInertia.SolidBoxWithMass(2.75, 0.18, 0.1, 0.05))
        feet = [(sx * 0.2, sy * 0.15) for sx in (-1, 0, 1) for sy in (-1, 1)]
        for k, (fx, fy) in enumerate(feet):
            props = ProximityProperties()
            # Like the robot's feet (models/make_hexapod.py): r 1 cm, hint 1.5 cm, 2 MPa.
            AddCompliantHydroelasticProperties(0.015, 2e6, props)
            AddContactMaterial(
                dissipation=2.0, friction=CoulombFriction(0.8, 0.8), properties=props
            )
            plant.RegisterCollisionGeometry(
                body, RigidTransform([fx, fy, -0.1]), Sphere(0.01), f"foot{k}", props
            )
        plant.Finalize()
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
        core = RenderCameraCore(
            "vtk", CameraInfo(424, 240, np.deg2rad(58)), ClippingRange(0.1, 10), RigidTransform()
        )
        x, y, yaw = hf.start_hint
        if kind == "blocks":  # off the flat clearing, onto the blocks
            x += 1.0
        X_WC = RigidTransform(RollPitchYaw(-np.pi / 2 - 0.5, 0, yaw - np.pi / 2), [x, y, 0.35])
        cam = builder.AddSystem(
            RgbdSensor(
                scene_graph.world_frame_id(), X_WC, DepthRenderCamera(core, DepthRange(0.1, 10))
            )
        )
        builder.Connect(scene_graph.get_query_output_port(), cam.query_object_input_port())
        diagram = builder.Build()
        sim = Simulator(diagram)
        ctx = sim.get_mutable_context()
        pc = plant.GetMyMutableContextFromRoot(ctx)
        plant.SetFreeBodyPose(pc, body, RigidTransform([x, y, hf.height_at(x, y) + 0.15]))
        sim.Initialize()
        t4 = time.perf_counter()
        sim.AdvanceTo(sim_time)
        t5 = time.perf_counter()
        cam_ctx = cam.GetMyContextFromRoot(ctx)
        cam.depth_image_32F_output_port().Eval(cam_ctx)  # first render loads the meshes
        plant.SetFreeBodyPose(pc, body, RigidTransform([x + 0.01, y, hf.height_at(x, y) + 0.2]))
        t6 = time.perf_counter()
        cam.depth_image_32F_output_port().Eval(cam_ctx)
        t7 = time.perf_counter()
        rows.append(
            {
                "kind": kind,
                "size_m": size,
                "samples": int(hf.heights.size),
                "generate_s": round(t1 - t0, 3),
                "export_cold_s": round(t2 - t1, 3),
                "export_cached_s": round(t3 - t2, 4),
                "tiles": len(files.tiles),
                "triangles_collision": files.triangles_collision,
                "triangles_visual": files.triangles_visual,
                "six_feet_rtf": round(sim_time / (t5 - t4), 2),
                "depth_render_ms": round(1000 * (t7 - t6), 1),
                "textures_s": round(textures_s, 2),
            }
        )
    return rows
