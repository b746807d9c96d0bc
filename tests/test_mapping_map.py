"""The quadtree map as a whole: expansion (4.3.6), the cache window and its reset-area rule
(4.3.3), waypoints, visited cells, clearing under the robot, snapshots and memory."""

import copy
import tracemalloc

import numpy as np
import pytest

from hexdrake.mapping import CellClass, DenseLayers, ElevationMap, MapParams, MapSnapshot
from hexdrake.mapping.frontiers import frontier_mask
from hexdrake.mapping.quadtree import TileQuadtree
from hexdrake.mapping.synthetic import rough_height
from hexdrake.mapping.traversability import classify

RES = 0.1


def params(**kw) -> MapParams:
    base = dict(resolution=RES, sensor_range=1e3, body_radius=0.0, window_size=3.0)
    base.update(kw)
    return MapParams(**base)


def cell_points(x0, y0, x1, y1, height=rough_height, hole=None) -> np.ndarray:
    """One point at the centre of each cell of [x0, x1) x [y0, y1), minus a disc `hole`."""
    i, j = np.meshgrid(
        np.arange(round(x0 / RES), round(x1 / RES)),
        np.arange(round(y0 / RES), round(y1 / RES)),
        indexing="ij",
    )
    x, y = (i.ravel() + 0.5) * RES, (j.ravel() + 0.5) * RES
    keep = np.ones(x.size, bool)
    if hole is not None:
        keep = (x - hole[0]) ** 2 + (y - hole[1]) ** 2 > hole[2] ** 2
    return np.column_stack([x, y, height(x, y)])[keep]


def test_quadtree_lookup_matches_a_dictionary():
    rng = np.random.default_rng(0)
    tree = TileQuadtree(4)
    coords = rng.integers(-300, 300, size=(400, 2))
    ids = tree.ensure_tiles(coords[:, 0], coords[:, 1])
    ref = {}
    for (a, b), k in zip(coords.tolist(), ids.tolist(), strict=True):
        assert ref.setdefault((a, b), k) == k  # duplicates map to the same tile
    probe = np.concatenate([coords, rng.integers(-400, 400, size=(400, 2))])
    got = tree.lookup(probe[:, 0], probe[:, 1])
    want = [ref.get((a, b), 0) for a, b in probe.tolist()]
    np.testing.assert_array_equal(got, want)
    assert np.array_equal(tree.tile_coords[ids], coords)


def test_lookup_grid_is_kept_until_the_tree_gains_a_tile():
    """lookup_grid keeps the last rectangle's ids (read-only) and gives the fresh lookup again
    after any new tile, inside the rectangle or beyond the root (a new root)."""
    rng = np.random.default_rng(3)
    tree = TileQuadtree(4)
    tree.ensure_tiles(rng.integers(-20, 20, 30), rng.integers(-20, 20, 30))

    def fresh(i0, j0, ni, nj):
        i, j = np.meshgrid(np.arange(i0, i0 + ni), np.arange(j0, j0 + nj), indexing="ij")
        return tree.lookup(i, j)

    g = tree.lookup_grid(-10, -8, 25, 21)
    np.testing.assert_array_equal(g, fresh(-10, -8, 25, 21))
    assert not g.flags.writeable
    assert tree.lookup_grid(-10, -8, 25, 21) is g  # kept
    for ti, tj in ([3, 4], [500, -700], [-9, 12]):  # inside; a new root; inside again
        if tree.lookup(np.array([ti]), np.array([tj]))[0]:
            continue
        tree.ensure_tiles([ti], [tj])
        got = tree.lookup_grid(-10, -8, 25, 21)
        np.testing.assert_array_equal(got, fresh(-10, -8, 25, 21))
        if -10 <= ti < 15 and -8 <= tj < 13:
            assert got[ti + 10, tj + 8] > 0
    t = TileQuadtree(4)  # a tile beside another in its 2 x 2 block: a new tile, no new node
    t.ensure_tiles([0], [0])
    assert t.lookup_grid(0, 0, 2, 2)[0, 1] == 0
    nodes = t.n_nodes
    t.ensure_tiles([0], [1])
    assert t.n_nodes == nodes and t.lookup_grid(0, 0, 2, 2)[0, 1] > 0
    other = tree.lookup_grid(-11, -8, 25, 21)  # another rectangle
    np.testing.assert_array_equal(other, fresh(-11, -8, 25, 21))
    c = copy.deepcopy(tree)  # a copy goes its own way
    c.ensure_tiles([14], [12])
    np.testing.assert_array_equal(tree.lookup_grid(-11, -8, 25, 21), fresh(-11, -8, 25, 21))
    assert c.lookup_grid(-10, -8, 25, 21)[24, 20] > 0
    assert tree.lookup_grid(-10, -8, 25, 21)[24, 20] == fresh(-10, -8, 25, 21)[24, 20]


def test_a_visit_alone_copies_no_height_layer_of_the_window():
    """A process() whose only change is the visit (the robot stood still, no insert) keeps the
    window's heights, variances and distance cost (the same arrays: a window's copy is all of
    it), and the window still equals one read afresh."""
    kw = dict(window_size=4.0, variance_growth=0.0, c_min=2)
    m = ElevationMap(params(**kw))
    m.insert(cell_points(-1.0, -1.0, 3.0, 3.0), [1.0, 1.0, 2.0])
    m.process([1.0, 1.0, 0.3], time=0.0)
    w0 = m._window
    m.process([1.3, 1.1, 0.3], time=1.0)  # a visit 0.3 m on: new visited cells, same heights
    w1 = m._window
    assert w1.elevation is w0.elevation and w1.variance is w0.variance
    assert w1.cost is w0.cost
    ref = copy.deepcopy(m)
    ref._wcache = None
    ref.process([1.3, 1.1, 0.3], time=1.0)
    for name in ("elevation", "variance", "cell_class", "cost"):
        np.testing.assert_array_equal(getattr(w1, name), getattr(ref._window, name))
    m.insert(cell_points(1.0, 1.0, 1.5, 1.5, height=lambda x, y: 0.5 + 0 * x), [1, 1, 2.0])
    m.process([1.3, 1.1, 0.3], time=2.0)  # a height changed: a new array
    assert m._window.elevation is not w1.elevation


def test_expansion_keeps_content():
    m = ElevationMap(params())
    m.insert(cell_points(0.0, 0.0, 2.0, 2.0), [1.0, 1.0, 2.0])
    m.process([1.0, 1.0])
    before = m.dense(0.0, 0.0, 2.0, 2.0)
    level0 = m._tree.root_level
    for far in ([-60.0, 35.0], [45.0, -70.0], [200.0, 210.0]):
        pts = cell_points(far[0], far[1], far[0] + 0.5, far[1] + 0.5)
        m.insert(pts, [far[0], far[1], 2.0])
    assert m._tree.root_level > level0 + 5
    after = m.dense(0.0, 0.0, 2.0, 2.0)
    for name in ("elevation", "variance", "cell_class"):
        np.testing.assert_array_equal(getattr(after, name), getattr(before, name))
    far = m.dense(200.0, 210.0, 200.5, 210.5)
    np.testing.assert_allclose(far.elevation.ravel(), cell_points(200, 210, 200.5, 210.5)[:, 2],
                               rtol=1e-6)  # fmt: skip


def reference_classes(p: MapParams, pts, visited_at) -> DenseLayers:
    """Classes computed on one big dense array (no windows at all)."""
    m = ElevationMap(p)
    m.insert(pts, [0.0, 0.0, 5.0])
    for c in visited_at:
        m.mark_visited(c)
    _, elev, visited = m._gather(-40, -40, 80, 80, ("elevation", "visited"))
    cls = classify(elev, p.max_step, p.robot_radius / p.resolution)
    cls[frontier_mask(cls, visited)] = CellClass.FRONTIER
    T = p.tile_cells
    return DenseLayers(elev, elev, cls, elev, [-40 * T * RES, -40 * T * RES], RES)


def test_two_overlapping_windows_equal_one_large_window():
    pts = cell_points(-1.5, -1.0, 5.0, 4.5, hole=(2.2, 1.5, 0.6))
    centres = [np.array([1.0, 1.2]), np.array([2.0, 1.2]), np.array([1.6, 1.6])]
    small = ElevationMap(params(window_size=3.0))
    large = ElevationMap(params(window_size=6.0))
    for m in (small, large):
        m.insert(pts, [0.0, 0.0, 5.0])
        for c in centres:
            m.mark_visited(c)
    small.process(centres[0])
    small.process(centres[1])
    large.process(centres[2])
    ref = reference_classes(params(), pts, centres)
    box = large.window_bounds(centres[2], inner=True)
    L_small, L_large = small.dense(*box), large.dense(*box)
    ij = ref.world_to_index(L_small.index_to_world(np.indices(L_small.shape).transpose(1, 2, 0)))
    ref_cls = ref.cell_class[ij[..., 0], ij[..., 1]]
    np.testing.assert_array_equal(L_large.cell_class, ref_cls)
    xy = L_small.index_to_world(np.indices(L_small.shape).transpose(1, 2, 0))
    covered = np.zeros(L_small.shape, bool)
    for c in centres[:2]:
        b = small.window_bounds(c, inner=True)
        covered |= (
            (xy[..., 0] > b[0]) & (xy[..., 0] < b[2]) & (xy[..., 1] > b[1]) & (xy[..., 1] < b[3])
        )
    assert covered.sum() == 30 * 22  # the two inner parts: x in [-0.3, 2.7), y in [-0.3, 1.9)
    np.testing.assert_array_equal(L_small.cell_class[covered], ref_cls[covered])
    classes = set(np.unique(ref_cls[covered]).tolist())
    assert {CellClass.UNTRAVERSABLE, CellClass.GROWN, CellClass.FRONTIER} <= classes


def test_waypoints_are_frontier_cells_and_are_dropped_when_explored():
    m = ElevationMap(params(window_size=4.0))
    hole = (1.5, 1.5, 0.7)
    flat = lambda x, y: 0.0 * x  # noqa: E731
    m.insert(cell_points(0.0, 0.0, 3.0, 3.0, height=flat, hole=hole), [0.0, 0.0, 5.0])
    m.process([0.4, 0.4])
    wp = m.waypoints
    assert wp.shape[0] >= 2 and wp.shape[1] == 2
    L = m.dense(0.0, 0.0, 3.0, 3.0)
    ij = L.world_to_index(wp)
    assert np.all(L.cell_class[ij[:, 0], ij[:, 1]] == CellClass.FRONTIER)
    r = np.linalg.norm(wp - hole[:2], axis=1)
    edge = np.min(np.abs(np.concatenate([wp, 3.0 - wp], axis=1)), axis=1)
    assert np.all(((r > 0.6) & (r < 0.9)) | (edge < 0.2))  # on the rim of the hole or the edge
    assert np.sum(r < 0.9) >= 2
    # a far window does not touch them ...
    m.insert(cell_points(30.0, 30.0, 31.0, 31.0, height=flat), [30.0, 30.0, 5.0])
    m.process([30.5, 30.5])
    assert all(np.any(np.all(np.isclose(m.waypoints, w), axis=1)) for w in wp)
    # ... filling the hole removes them
    m.insert(cell_points(0.0, 0.0, 3.0, 3.0, height=flat), [0.0, 0.0, 5.0])
    m.process([0.4, 0.4])
    assert np.all(np.linalg.norm(m.waypoints - hole[:2], axis=1) > 0.9)


def test_a_small_enclosed_hole_is_no_frontier_and_a_larger_one_is():
    """An unknown patch of at most max_hole_m2 enclosed by measured cells (no point fell in
    it) makes no frontier; one larger makes the frontier cells round its rim; one at the
    known ground's edge is part of the unknown beyond (a real frontier); 0 turns it off."""
    flat = lambda x, y: 0.0 * x  # noqa: E731
    for hole, frontier in (((1.5, 1.5, 0.12), False), ((1.5, 1.5, 0.3), True)):
        m = ElevationMap(params(window_size=8.0))
        pts = cell_points(0.0, 0.0, 3.0, 3.0, height=flat, hole=hole)
        m.insert(pts, [0.0, 0.0, 5.0])
        m.process([0.4, 0.4])
        L = m.dense(0.0, 0.0, 3.0, 3.0)
        xy = L.index_to_world(np.indices(L.shape).transpose(1, 2, 0))
        r = np.linalg.norm(xy - hole[:2], axis=-1)
        unknown = L.cell_class == CellClass.UNKNOWN
        area = float(np.sum(unknown & (r < 0.5))) * RES**2
        assert (area <= MapParams().max_hole_m2) != frontier, area  # the cases are what they say
        rim = (L.cell_class == CellClass.FRONTIER) & (r < hole[2] + 2 * RES)
        assert rim.any() == frontier, (hole, int(rim.sum()))
        near = np.linalg.norm(m.waypoints - hole[:2], axis=1) < hole[2] + 0.2
        assert near.any() == frontier
    # the same small hole with the rule off, and the small hole cut by the known edge
    m = ElevationMap(params(window_size=8.0, max_hole_m2=0.0))
    m.insert(cell_points(0.0, 0.0, 3.0, 3.0, height=flat, hole=(1.5, 1.5, 0.12)), [0, 0, 5.0])
    m.process([0.4, 0.4])
    assert np.sum(m.dense(0.0, 0.0, 3.0, 3.0).cell_class == CellClass.FRONTIER) > 0
    m = ElevationMap(params(window_size=8.0))
    m.insert(cell_points(0.0, 0.0, 3.0, 3.0, height=flat, hole=(1.5, 2.95, 0.12)), [0, 0, 5.0])
    m.process([0.4, 0.4])
    L = m.dense(0.0, 0.0, 3.0, 3.0)
    xy = L.index_to_world(np.indices(L.shape).transpose(1, 2, 0))
    rim = np.linalg.norm(xy - [1.5, 2.95], axis=-1) < 0.3
    assert np.any((L.cell_class == CellClass.FRONTIER) & rim)


def test_enclosed_holes_by_hand():
    from hexdrake.mapping.frontiers import enclosed_holes

    u = np.zeros((8, 8), bool)
    u[2, 2] = u[3, 3] = True  # diagonal neighbours (8-connected): one patch of 2
    u[5:7, 5:7] = True  # a 2 x 2 patch
    u[0, 5] = True  # touches the edge: not known to be enclosed
    want = np.zeros_like(u)
    want[2, 2] = want[3, 3] = True
    want[5:7, 5:7] = True
    np.testing.assert_array_equal(enclosed_holes(u, 4), want)
    want[5:7, 5:7] = False  # 4 cells > 3
    np.testing.assert_array_equal(enclosed_holes(u, 3), want)
    assert not enclosed_holes(u, 0).any()


def test_process_marks_visited_and_visited_cells_are_no_frontier():
    m = ElevationMap(params(window_size=4.0))
    flat = lambda x, y: 0.0 * x  # noqa: E731
    m.insert(cell_points(0.0, 0.0, 2.0, 2.0, height=flat), [1.0, 1.0, 5.0])
    m.process([1.0, 1.95])  # robot at the upper edge of the known square
    L = m.dense(0.0, 0.0, 2.0, 2.0)
    near = np.linalg.norm(L.index_to_world(np.indices(L.shape).transpose(1, 2, 0))
                          - [1.0, 1.95], axis=-1) <= 0.25  # fmt: skip
    assert not np.any(L.cell_class[near] == CellClass.FRONTIER)
    assert np.any(L.cell_class[:, -1] == CellClass.FRONTIER)


def test_clear_untraversable_under_the_robot():
    m = ElevationMap(params(window_size=4.0))
    step = lambda x, y: 0.2 * (x > 1.0)  # noqa: E731
    m.insert(cell_points(0.0, 0.0, 2.0, 2.0, height=step), [1.0, 1.0, 5.0])
    m.process([1.0, 1.0])
    s0 = m.snapshot()
    ij = s0.layers.world_to_index([1.02, 1.0])
    assert s0.layers.cell_class[ij[0], ij[1]] == CellClass.UNTRAVERSABLE
    n = m.clear_untraversable([1.0, 1.0], 0.3)
    assert n > 0
    s1 = m.snapshot()
    L = m.dense(0.0, 0.0, 2.0, 2.0)
    p = L.index_to_world(np.indices(L.shape).transpose(1, 2, 0))
    near = np.linalg.norm(p - [1.0, 1.0], axis=-1) <= 0.3
    bad = (L.cell_class == CellClass.UNTRAVERSABLE) | (L.cell_class == CellClass.GROWN)
    assert not np.any(bad & near) and np.any(bad & ~near)
    assert s1.layers.cell_class[ij[0], ij[1]] == CellClass.TRAVERSABLE
    assert s1.layers.cost[ij[0], ij[1]] < s0.layers.cost[ij[0], ij[1]]
    m.process([1.0, 1.0])  # temporary: the next update classifies them again
    assert m.snapshot().layers.cell_class[ij[0], ij[1]] == CellClass.UNTRAVERSABLE


def test_snapshot_is_immutable_with_waypoints_and_time():
    m = ElevationMap(params(window_size=4.0))
    m.insert(cell_points(0.0, 0.0, 2.0, 2.0), [1.0, 1.0, 5.0])
    m.process([1.0, 1.0, 0.3], time=2.5)
    s = m.snapshot()
    assert isinstance(s, MapSnapshot) and s.time == 2.5
    b = m.window_bounds([1.0, 1.0])
    assert np.allclose(s.layers.origin, b[:2])
    assert s.layers.shape == (round((b[2] - b[0]) / RES), round((b[3] - b[1]) / RES))
    assert (b[2] - b[0]) >= 4.0 and np.allclose(np.array(b) / RES, np.round(np.array(b) / RES))
    np.testing.assert_array_equal(s.waypoints, m.waypoints)
    # read-only (shared with the map's window and by deep copies): a write fails loudly
    for a in (s.layers.elevation, s.layers.variance, s.layers.cell_class, s.layers.cost,
              s.waypoints):  # fmt: skip
        with pytest.raises(ValueError, match="read-only"):
            a[...] = 0
    assert copy.deepcopy(s) is s
    # and the map's later updates do not reach it
    before = [a.copy() for a in (s.layers.elevation, s.layers.cell_class, s.layers.cost)]
    m.insert(cell_points(0.0, 0.0, 2.0, 2.0) + [0, 0, 0.5], [1.0, 1.0, 5.0])
    m.process([1.2, 1.0, 0.3], time=3.0)
    m.clear_untraversable([1.0, 1.0], 1.0)
    for a, b0 in zip((s.layers.elevation, s.layers.cell_class, s.layers.cost), before, strict=True):
        np.testing.assert_array_equal(a, b0)
    s2 = m.snapshot([1.0, 1.0])
    assert not np.array_equal(s2.layers.elevation, s.layers.elevation, equal_nan=True)
    # the cost of the cached window equals the cost of dense() in the inner part
    d = m.dense(*m.window_bounds([1.0, 1.0]))
    k = m.margin_cells + 11
    np.testing.assert_allclose(s2.layers.cost[k:-k, k:-k], d.cost[k:-k, k:-k], atol=1e-6)
    with pytest.raises(ValueError, match="center_W"):
        ElevationMap(params()).snapshot()


def test_dense_all_covers_the_known_area():
    m = ElevationMap(params())
    assert m.dense_all().shape == (1, 1)
    m.insert(cell_points(-3.0, 1.0, -2.0, 2.5), [-2.5, 1.5, 5.0])
    L = m.dense()
    assert np.isfinite(L.elevation).sum() == 10 * 15
    x0, y0 = L.origin
    assert x0 <= -3.0 and y0 <= 1.0
    assert x0 + L.shape[0] * RES >= -2.0 and y0 + L.shape[1] * RES >= 2.5


@pytest.mark.parametrize("bad", [[1.0], [1.0, 2.0, 3.0, 4.0], [[1.0, 2.0]], [np.nan, 0.0]])
def test_bad_process_inputs(bad):
    with pytest.raises(ValueError, match="robot_position_W"):
        ElevationMap(params()).process(bad)


def test_bad_dense_bounds():
    with pytest.raises(ValueError, match="xmin < xmax"):
        ElevationMap(params()).dense(1.0, 0.0, 0.0, 1.0)


def test_memory_bytes_matches_tracemalloc():
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        m = ElevationMap(params())
        for k in range(10):
            m.insert(cell_points(4.0 * k, 0.0, 4.0 * k + 4.0, 4.0), [4.0 * k, 2.0, 5.0])
        used = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert m.memory_bytes() == pytest.approx(used, rel=0.1)
    m.shrink_to_fit()
    per_cell = 4 + 4 + 1 + 1
    assert m.memory_bytes() < 1.1 * m.tile_count * 64 * per_cell + m.node_count * 16 + 2000


def test_bad_helper_inputs():
    m = ElevationMap(params())
    with pytest.raises(ValueError, match="radius"):
        m.clear_untraversable([0.0, 0.0], -1.0)
    with pytest.raises(ValueError, match="center_W"):
        m.clear_untraversable([0.0], 1.0)
    with pytest.raises(ValueError, match="position_W"):
        m.mark_visited([[0.0, 1.0, 2.0]])
    with pytest.raises(ValueError, match="center_W"):
        m.window_bounds("here")


def test_incremental_process_equals_full_recomputation():
    from hexdrake.mapping.synthetic import camera_rotation, depth_cloud

    p = MapParams(resolution=0.05, window_size=4.0)
    inc, full = ElevationMap(p), ElevationMap(p)
    for k in range(14):
        yaw = 0.35 * k
        xy = np.array([0.15 * k, 0.05 * k * (k % 3)])
        o = np.array([xy[0], xy[1], rough_height(*xy) + 0.3])
        R = camera_rotation(yaw, np.radians(30))
        pts = depth_cloud(o, R, n_points=15_000, noise=0.002, seed=k)
        for m in (inc, full):
            m.insert(pts, o, R)
        if k == 7:
            for m in (inc, full):
                m.clear_untraversable(o, 0.4)
        inc.process(o)
        full.process(o, full=True)
        a, b = inc.snapshot(), full.snapshot()
        np.testing.assert_array_equal(a.layers.cell_class, b.layers.cell_class)
        np.testing.assert_allclose(a.layers.cost, b.layers.cost, atol=1e-6)
        np.testing.assert_array_equal(a.waypoints, b.waypoints)
    np.testing.assert_array_equal(inc.dense_all().cell_class, full.dense_all().cell_class)
    assert CellClass.FRONTIER in a.layers.cell_class and CellClass.GROWN in a.layers.cell_class


def test_process_all_classifies_beyond_the_cache_window():
    """After a rebuild (loop closure) every known cell gets its class and frontiers, not only
    the window around the robot: the same classes as one window holding everything."""
    pts = np.vstack([cell_points(0.0, 0.0, 2.0, 2.0), cell_points(6.0, 0.0, 8.0, 2.0)])
    small = ElevationMap(params(window_size=3.0))
    large = ElevationMap(params(window_size=20.0))
    for m in (small, large):
        m.insert(pts, [4.0, 1.0, 5.0])
    small.process_all([1.0, 1.0])
    large.process([4.0, 1.0], full=True, visit=False)
    large.mark_visited([1.0, 1.0])
    large.process([4.0, 1.0], full=True, visit=False)
    far = small.dense(6.0, 0.0, 8.0, 2.0)
    ref = large.dense(6.0, 0.0, 8.0, 2.0)
    np.testing.assert_array_equal(far.cell_class, ref.cell_class)
    assert np.mean(far.cell_class != CellClass.UNKNOWN) > 0.9
    assert (small.waypoints[:, 0] > 5.0).any() and (small.waypoints[:, 0] < 3.0).any()
    # only the robot's position is a visit, not the window centres
    plain = ElevationMap(params(window_size=3.0))
    plain.insert(pts, [4.0, 1.0, 5.0])
    plain.process([1.0, 1.0])
    assert np.all(plain.dense(6.0, 0.0, 8.0, 2.0).cell_class == CellClass.UNKNOWN)
    visited = small.dense(0.0, 0.0, 8.0, 2.0)  # FRONTIER needs a not-visited cell (rule 4)
    assert (
        visited.cell_class[visited.world_to_index([7.0, 1.0])[0] - 5 :] == CellClass.FRONTIER
    ).any()


def test_grow_variance_adds_drift_noise_to_known_cells_only():
    m = ElevationMap(params(variance_growth=1e-3))
    m.insert(cell_points(0.0, 0.0, 1.0, 1.0), [0.5, 0.5, 2.0])
    before = m.dense(-0.5, -0.5, 1.5, 1.5).variance.copy()
    m.grow_variance(2.0)
    after = m.dense(-0.5, -0.5, 1.5, 1.5).variance
    known = np.isfinite(before)
    assert known.any() and (~known).any()
    np.testing.assert_allclose(after[known], before[known] + 2e-3, rtol=1e-5)
    assert np.all(np.isinf(after[~known]))
    off = ElevationMap(params())  # variance_growth 0: the thesis's fusion, nothing added
    off.insert(cell_points(0.0, 0.0, 1.0, 1.0), [0.5, 0.5, 2.0])
    v0 = off.dense(0.0, 0.0, 1.0, 1.0).variance.copy()
    off.grow_variance(5.0)
    np.testing.assert_array_equal(off.dense(0.0, 0.0, 1.0, 1.0).variance, v0)


def test_insert_from_camera_equals_world_inserts():
    """A cloud given in the camera frame with its pose lands where the world cloud does."""
    X_WC = np.eye(4)
    X_WC[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # optical axis along world +x
    X_WC[:3, 3] = [0.0, 0.0, 0.4]
    world = [cell_points(0.5, -1.0, 2.5, 1.0), cell_points(1.0, -0.5, 3.0, 1.5)]
    direct = ElevationMap(params())
    for pts in world:
        direct.insert(pts, X_WC[:3, 3], R_WC=X_WC[:3, :3], robot_position_W=[0.0, 0.0, 0.3])
        direct.mark_visited([0.0, 0.0, 0.3])
    to_C = [(pts - X_WC[:3, 3]) @ X_WC[:3, :3] for pts in world]
    rebuilt = ElevationMap(params())
    for p_C in to_C:
        rebuilt.insert_from_camera(p_C, X_WC, [0.0, 0.0, 0.3])
        rebuilt.mark_visited([0.0, 0.0, 0.3])
    a, b = direct.dense(0.0, -1.0, 3.0, 1.5), rebuilt.dense(0.0, -1.0, 3.0, 1.5)
    np.testing.assert_allclose(a.elevation, b.elevation, atol=1e-6)
    np.testing.assert_allclose(a.variance, b.variance, rtol=1e-5)
    with pytest.raises(ValueError, match="4x4"):
        rebuilt.insert_from_camera(to_C[0], np.eye(3))


@pytest.mark.timeout(30)
def test_dense_views_of_a_sparse_map_stay_bounded():
    from hexdrake.mapping.elevation_map import MAX_DENSE_CELLS, MapTooLargeError

    m = ElevationMap(MapParams(resolution=0.075))
    rng = np.random.default_rng(2)
    for c in (0.0, 707.0):  # two clouds 1 km apart: a 9.4k^2 bounding box (0.9 GB per layer)
        o = np.array([c, c, 0.4])
        pts = o + np.column_stack(
            [rng.uniform(0.3, 2.0, 3000), rng.uniform(-1, 1, 3000), rng.normal(-0.4, 0.01, 3000)]
        )
        m.insert(pts, o)
    tracemalloc.start()
    try:
        with pytest.raises(MapTooLargeError, match=r"MAX_DENSE_CELLS.*save\(\)") as e:
            m.dense_all()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10e6 and str(MAX_DENSE_CELLS) in str(e.value)
    with pytest.raises(MapTooLargeError):
        m.to_image()
    part = m.dense(700.0, 700.0, 712.0, 712.0)  # the tiled alternatives: a part, or the file
    assert max(part.shape) <= 161 and np.isfinite(part.elevation).sum() > 100


def test_mark_visited_many_equals_marking_one_by_one():
    rng = np.random.default_rng(4)
    pts = rng.uniform(0.0, 2.0, (40, 2))
    a, b = ElevationMap(params()), ElevationMap(params())
    for q in pts:
        a.mark_visited(q)
    b.mark_visited_many(pts)
    va = a.dense(-1.0, -1.0, 3.0, 3.0)
    vb = b.dense(-1.0, -1.0, 3.0, 3.0)
    ta, tb = a._tree, b._tree
    ids_a = ta.lookup_grid(-5, -5, 20, 20)
    ids_b = tb.lookup_grid(-5, -5, 20, 20)
    assert np.array_equal(ta.visited[ids_a], tb.visited[ids_b])
    assert ta.visited[ids_a].sum() > 40 and va.shape == vb.shape


@pytest.mark.parametrize("seed,tile", [(0, 8), (1, 8), (2, 8), (3, 4), (4, 4)])
def test_reused_window_equals_reading_it_afresh(seed, tile):
    """process() reuses its last window's layers and frontier cells where no tile changed; the
    same operations with that reuse switched off (the window read from the tiles every time)
    give identical windows, tiles and waypoints: inserts, roofs, walks within one window and
    across windows, clears, variance growth, a deep copy that goes its own way, tiles written
    whole, waypoints set, windows processed without a visit; tiles of 4 cells (narrower than
    the classes' margin) too."""
    rng = np.random.default_rng(seed)
    kw = dict(window_size=4.0, variance_growth=1e-3, min_clearance=0.5, c_min=2,
              tile_cells=tile)  # fmt: skip
    a, b = ElevationMap(params(**kw)), ElevationMap(params(**kw))
    p = np.array([1.0, 1.0, 0.3])

    def both(name, *args, **kw):
        getattr(a, name)(*args, **kw)
        b._wcache = None  # read afresh
        getattr(b, name)(*args, **kw)

    def same(x, y):
        wx, wy = x._window, y._window
        for name in ("elevation", "variance", "cell_class", "cost"):
            np.testing.assert_array_equal(getattr(wx, name), getattr(wy, name), err_msg=name)
        np.testing.assert_array_equal(x.waypoints, y.waypoints)
        dx, dy = x.dense_all(), y.dense_all()
        np.testing.assert_array_equal(dx.elevation, dy.elevation)
        np.testing.assert_array_equal(dx.variance, dy.variance)
        np.testing.assert_array_equal(dx.cell_class, dy.cell_class)

    for step in range(40):
        k = rng.integers(6)
        if k <= 1:  # a patch of ground (and sometimes a roof over it) near the robot
            c = p[:2] + rng.uniform(-1.5, 1.5, 2)
            pts = cell_points(c[0], c[1], c[0] + rng.uniform(0.2, 1.0), c[1] + 0.6)
            if rng.random() < 0.3:
                pts = np.vstack([pts, pts[::3] + [0, 0, 1.5]])
            both("insert", pts, [c[0], c[1], 5.0], robot_position_W=p)
        elif k == 2:  # a step within the window
            p = p + np.r_[rng.uniform(-0.05, 0.05, 2), 0]
        elif k == 3 and rng.random() < 0.3:  # a jump to another window
            p = p + np.r_[rng.uniform(-3, 3, 2), 0]
        elif k == 4 and rng.random() < 0.5:
            both("clear_untraversable", p[:2], 0.6)
        elif k == 5 and rng.random() < 0.3:
            both("grow_variance", 0.5)
        elif k == 5 and rng.random() < 0.3:  # a whole tile written, classes as given
            T = a._tree.T
            tij = np.floor((p[:2] + rng.uniform(-1.5, 1.5, 2)) / (T * RES)).astype(int)
            cls = rng.choice([CellClass.TRAVERSABLE, CellClass.UNTRAVERSABLE], (1, T, T))
            both("write_tiles", [tij], np.zeros((1, T, T)), np.full((1, T, T), 1e-4), cls)
        elif k == 4:
            wp = rng.uniform(-2, 4, (3, 2))
            both("set_waypoints", wp)
        visit = rng.random() < 0.7
        both("process", p, time=float(step), visit=visit)
        same(a, b)
        if step == 20:  # copies: one goes on, the other keeps the old
            a_old, b_old = copy.deepcopy(a), copy.deepcopy(b)
    same(a_old, b_old)
    both("process", p + [0.02, 0, 0], time=99.0)
    same(a, b)
    a_old.process(p, time=50.0)
    b_old._wcache = None
    b_old.process(p, time=50.0)
    same(a_old, b_old)


def test_reused_window_keeps_a_margin_tiles_new_classes():
    """Tiles of 4 cells, the classes' margin 5: a wall's cell cleared in the window's margin
    band changes no class of the inner part, but the window (and the next one built on it)
    must carry the cleared class, as a window read afresh does."""
    kw = dict(window_size=4.0, c_min=2, tile_cells=4)
    a, b = ElevationMap(params(**kw)), ElevationMap(params(**kw))
    assert a.margin_cells > a._tree.T
    p = np.array([1.0, 1.0, 0.3])

    def wall(x, y):
        return np.where(np.abs(x - 2.6) < 0.15, 1.0, 0.0)

    def both(name, *args, **kw):
        getattr(a, name)(*args, **kw)
        b._wcache = None
        getattr(b, name)(*args, **kw)

    both("insert", cell_points(-1.0, -1.0, 4.0, 3.0, height=wall), [1, 1, 5.0])
    both("process", [2.0, 1.0], time=0.0, visit=False)  # the wall's classes
    both("process", p, time=0.0)
    q = np.array([2.65, 1.0])  # a wall cell in the window's margin band
    ij = a._window.world_to_index(q)
    assert a._window.cell_class[ij[0], ij[1]] in (CellClass.UNTRAVERSABLE, CellClass.GROWN)
    both("clear_untraversable", q, 0.1)
    for t in (1.0, 2.0):
        both("process", p, time=t, visit=False)
        np.testing.assert_array_equal(a._window.cell_class, b._window.cell_class)
    assert a._window.cell_class[ij[0], ij[1]] == CellClass.TRAVERSABLE
