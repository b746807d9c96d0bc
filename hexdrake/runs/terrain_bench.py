"""The terrain benchmark behind `hexdrake bench terrain`: per terrain kind, generation and mesh
export time (cold and cached), triangle counts, the contact cost of a body on six sphere feet
resting on it (a real-time factor) and one 424 x 240 depth render (docs/terrain.md).
"""

import tempfile
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.terrain import build_terrain_probe
from hexdrake.terrain.config import TerrainConfig
from hexdrake.terrain.generators import make_terrain
from hexdrake.terrain.heightfield import Surface
from hexdrake.terrain.mesh import export_terrain
from hexdrake.terrain.textures import texture_png

KINDS = ("flat", "blocks", "corridor", "chimney", "yard", "tunnel")


def benchmark(kinds=KINDS, size=8.0, sim_time=2.0, cache_dir=None) -> list[dict]:
    """Per terrain kind: generation and mesh export time (cold and cached), triangle counts, the
    real-time factor of a 2.75 kg body dropped onto six compliant-hydroelastic sphere feet at the
    start hint (1 m ahead on blocks; the contact cost the walking simulation pays, without the
    robot), and one 424 x 240 depth render. The six textures are generated first (textures_s,
    once per machine in normal use)."""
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
        x, y, yaw = hf.start_hint
        if kind == "blocks":  # off the flat clearing, onto the blocks (inside a small world)
            x = min(x + 1.0, hf.extent[2] - 0.3)
        X_WC = RigidTransform(RollPitchYaw(-np.pi / 2 - 0.5, 0, yaw - np.pi / 2), [x, y, 0.35])
        probe = build_terrain_probe(hf, X_WC, cache_dir=cache)
        plant, body, cam = probe.plant, probe.body, probe.camera
        sim = Simulator(probe.diagram)
        ctx = sim.get_mutable_context()
        pc = plant.GetMyMutableContextFromRoot(ctx)
        plant.SetFreeBodyPose(pc, body, RigidTransform([x, y, hf.height_at(x, y) + 0.15]))
        sim.Initialize()
        t4 = time.perf_counter()
        sim.AdvanceTo(sim_time)
        t5 = time.perf_counter()
        cam_ctx = cam.GetMyContextFromRoot(ctx)
        depth = cam.GetOutputPort("depth_image_32f")
        depth.Eval(cam_ctx)  # first render loads the meshes
        plant.SetFreeBodyPose(pc, body, RigidTransform([x + 0.01, y, hf.height_at(x, y) + 0.2]))
        t6 = time.perf_counter()
        depth.Eval(cam_ctx)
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
