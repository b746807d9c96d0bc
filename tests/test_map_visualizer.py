import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform

from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.systems.map_visualizer import MapVisualizer, map_point_cloud


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def _snapshot():
    cls = np.zeros((6, 6), np.uint8)
    cls[1:5, 1:5] = CellClass.TRAVERSABLE
    cls[2, 2] = CellClass.UNTRAVERSABLE
    cls[4, 4] = CellClass.FRONTIER
    elev = np.where(cls > 0, 0.1, np.nan)
    layers = DenseLayers(elev, np.ones((6, 6)), cls, np.zeros((6, 6)), [1.0, 2.0], 0.1)
    return MapSnapshot(layers, np.array([[1.45, 2.45]]), time=0.2)


def test_map_point_cloud_colours_and_positions():
    cloud = map_point_cloud(_snapshot())
    assert cloud.size() == 16  # only known cells
    xyz = cloud.xyzs().T
    rgb = cloud.rgbs().T
    k = np.argmin(np.hypot(xyz[:, 0] - 1.25, xyz[:, 1] - 2.25))  # cell [2, 2]
    assert np.allclose(xyz[k, :2], [1.25, 2.25], atol=1e-6)
    assert rgb[k, 0] > 200 and rgb[k, 1] < 50  # red
    k = np.argmin(np.hypot(xyz[:, 0] - 1.45, xyz[:, 1] - 2.45))  # cell [4, 4]
    assert rgb[k, 2] > 200 and rgb[k, 0] < 50  # blue


def test_visualizer_draws_through_ports(meshcat):
    vis = MapVisualizer(meshcat, prefix="t")
    ctx = vis.CreateDefaultContext()
    vis.get_input_port(0).FixValue(ctx, _snapshot())
    vis.get_input_port(1).FixValue(ctx, np.array([[1.0, 2.0], [1.3, 2.2], [1.5, 2.5]]))
    vis.get_input_port(2).FixValue(ctx, RigidTransform([1.0, 2.0, 0.1]))
    vis.get_input_port(3).FixValue(ctx, RigidTransform([1.0, 2.01, 0.1]))
    vis.ForcedPublish(ctx)
    vis.get_input_port(2).FixValue(ctx, RigidTransform([1.1, 2.0, 0.1]))
    vis.ForcedPublish(ctx)
    for path in ("t/map", "t/waypoints", "t/planned_path", "t/true_path"):
        assert meshcat.HasPath(path), path
