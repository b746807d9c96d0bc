"""Exploration bounds (hexdrake.mapping.bounds, planning.bounds, the terrain's extent): cells
outside are untraversable and never frontiers, so an unwalled terrain explores to `complete`."""

import numpy as np
import pytest

from hexdrake.mapping import CellClass, ElevationMap, MapParams
from hexdrake.mapping.bounds import as_polygon, inside, rectangle

pytestmark = pytest.mark.timeout(120)


def test_inside_a_square_and_a_concave_polygon():
    sq = rectangle((0.0, 0.0, 2.0, 1.0))
    assert inside(sq, [0.5, 1.9, 2.1, 1.0], [0.5, 0.9, 0.5, -0.1]).tolist() == [
        True, True, False, False,
    ]  # fmt: skip
    L = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)  # an L
    assert inside(L, [0.5, 1.5, 1.5, 0.5], [0.5, 0.5, 1.5, 1.5]).tolist() == [
        True, True, False, True,
    ]  # fmt: skip
    with pytest.raises(ValueError, match="three or more"):
        as_polygon([[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="no area"):
        as_polygon([[0, 0], [1, 1], [2, 2]])
    with pytest.raises(ValueError, match="finite"):
        as_polygon([[0, 0], [1, np.nan], [2, 0]])


def test_cells_outside_the_bounds_are_untraversable_and_the_edge_no_frontier():
    """A flat 3 x 3 m patch seen whole, bounded at its edges: without bounds its rim is all
    frontier (the unknown beyond); with them no frontier is left, the cells within the robot
    radius of the edge are grown, and the unseen outside stays unknown."""
    res = 0.075
    x, y = np.meshgrid(np.arange(0.01, 3.0, 0.02), np.arange(0.01, 3.0, 0.02), indexing="ij")
    cloud = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    maps = []
    for bounds in (None, rectangle((0.0, 0.0, 3.0, 3.0))):
        m = ElevationMap(MapParams(resolution=res, sensor_range=10.0, window_size=8.0))
        m.set_bounds(bounds)
        m.insert(cloud, [1.5, 1.5, 1.0])
        m.process([1.5, 1.5])
        maps.append(m.dense(-0.6, -0.6, 3.6, 3.6))
    free, bounded = maps
    assert (free.cell_class == CellClass.FRONTIER).sum() > 100
    assert (bounded.cell_class == CellClass.FRONTIER).sum() == 0
    ij = bounded.world_to_index([[1.5, 1.5], [0.1, 1.5], [1.5, 2.95], [-0.3, 1.5]])
    cls = bounded.cell_class[ij[:, 0], ij[:, 1]]
    assert cls.tolist() == [CellClass.TRAVERSABLE, CellClass.GROWN, CellClass.GROWN,
                            CellClass.UNKNOWN]  # fmt: skip
    inner = bounded.world_to_index([0.0 + 0.26 + res, 1.5])
    assert bounded.cell_class[tuple(inner)] == CellClass.TRAVERSABLE  # beyond the radius


@pytest.mark.timeout(600)
def test_an_unwalled_heightfield_explores_to_complete(tmp_path):
    """The README's custom-terrain example on a 3 x 3 m field with no wall: its open edge was a
    frontier forever; bounded by the terrain's extent it completes and covers the reachable area."""
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun
    from hexdrake.scenarios import load_scenario

    rng = np.random.default_rng(0)
    z = np.cumsum(np.cumsum(rng.normal(0, 0.0004, (121, 121)), 0), 1)
    np.save(tmp_path / "heights.npy", z - z.mean())
    (tmp_path / "s.yaml").write_text(
        "name: open-field\nterrain:\n  heightfield: heights.npy\n  resolution: 0.025\n"
        "  origin: [0.0, 0.0]\nrobot:\n  start: [1.5, 1.5, 0.7]\ntime_limit_s: 400\n"
    )
    s = load_scenario(str(tmp_path / "s.yaml"))
    exp = build_exploration_diagram(s, fidelity="kinematic", source="truth")
    m = ExplorationRun(exp).run().metrics
    assert m["status"] == "complete" and m["coverage"] >= 0.95, m
    assert m["exploration_time_s"] < 400


def test_a_start_outside_the_bounds_is_refused():
    from hexdrake.diagrams.exploration import exploration_bounds
    from hexdrake.scenarios import load_scenario

    s = load_scenario("tiny")
    s.planning.bounds = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    s.robot.start = [2.0, 2.0, 0.0]
    with pytest.raises(ValueError, match=r"robot.start \(2.0, 2.0\) lies outside planning.bounds"):
        exploration_bounds(s, (0.0, 0.0, 3.0, 3.0))
    s.planning.bounds = []
    assert np.allclose(exploration_bounds(s, (0.0, 0.0, 3.0, 3.0)), rectangle((0, 0, 3, 3)))
