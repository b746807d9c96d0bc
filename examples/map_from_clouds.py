"""The mapping library alone, no simulator: fuse point clouds of a synthetic rough terrain into
the quadtree elevation map, classify it and save the picture and the map file.

    python examples/map_from_clouds.py [--out out/map_from_clouds]
"""

import argparse
from pathlib import Path

import numpy as np

from hexdrake.evaluation.plots import map_figure, save_figure
from hexdrake.mapping import CellClass, ElevationMap, MapParams

parser = argparse.ArgumentParser()
parser.add_argument("--out", default="out/map_from_clouds")
args = parser.parse_args()
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)

rng = np.random.default_rng(0)


def terrain(x, y):
    """Gentle waves plus a 20 cm step (a kerb) at x = 3 m."""
    return 0.03 * np.sin(2 * x) * np.cos(1.5 * y) + 0.2 * (x > 3.0)


m = ElevationMap(MapParams(resolution=0.05, max_step=0.08, robot_radius=0.25, sensor_range=3.0))
for k, x_robot in enumerate(np.arange(0.0, 2.5, 0.5)):  # the robot drives along y = 0
    sensor = np.array([x_robot, 0.0, 0.35])
    # A cloud of 50k ground points ahead of the sensor, with 5 mm of height noise.
    xy = sensor[:2] + rng.uniform([0.3, -1.5], [3.0, 1.5], size=(50_000, 2))
    z = terrain(xy[:, 0], xy[:, 1]) + rng.normal(0, 0.005, len(xy))
    m.insert(np.column_stack([xy, z]), sensor)
    m.process(sensor[:2])
    print(f"cloud {k}: {m.tile_count} tiles, {len(m.waypoints)} waypoints")

layers = m.dense_all()
counts = {c.name: int(np.count_nonzero(layers.cell_class == c)) for c in CellClass}
print("cells per class:", counts)
# The map as a figure (heights, classes, metric axes, scale bar); m.write_png() gives the bare
# raster, one pixel a cell.
fig = map_figure(layers, waypoints=m.waypoints, title="map from five clouds along y = 0")
save_figure(fig, out / "map.png")
m.save(out / "map.hxmap")
print("map memory", m.memory_bytes(), "bytes; wrote", out / "map.png", "and", out / "map.hxmap")
