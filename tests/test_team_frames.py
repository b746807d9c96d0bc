"""Unknown start poses (issue 14): the relative pose of two robots' frames found by registering
their maps, on hand-built views of a generated yard whose true relative pose is set by the test."""

import numpy as np
import pytest

from hexdrake.team.frames import (
    FramedMap,
    FrameSearchParams,
    Pose2,
    TeammateFrame,
    search_relative_pose,
)

RES = 0.075


@pytest.fixture(scope="module")
def yard():
    from hexdrake.scenarios import load_scenario
    from hexdrake.terrain.generators import make_terrain

    s = load_scenario("yard")
    return make_terrain(s.terrain, s.base_dir)


def _view_W(hf, c, r, rng):
    """The cells of the world lattice within r of c: (x, y, height + 3 mm noise)."""
    g = (np.arange(int(12 / RES)) + 0.5) * RES
    X, Y = np.meshgrid(g, g[: int(10 / RES)], indexing="ij")
    X, Y = X.ravel(), Y.ravel()
    k = np.hypot(X - c[0], Y - c[1]) < r
    return np.c_[X[k], Y[k], hf.height_at(X[k], Y[k]) + rng.normal(0, 0.003, k.sum())]


def _view_F(hf, c, r, X_WF, rng):
    """The same on the lattice of a frame F (X_WF: F in W), in F: another robot's map."""
    g = (np.arange(-200, 200) + 0.5) * RES
    X, Y = np.meshgrid(g, g, indexing="ij")
    F = np.c_[X.ravel(), Y.ravel()]
    W = X_WF.apply(F)
    k = (np.hypot(W[:, 0] - c[0], W[:, 1] - c[1]) < r) & np.all((W > 0.1) & (W < [11.9, 9.9]), 1)
    z = hf.height_at(W[k, 0], W[k, 1]) + rng.normal(0, 0.003, k.sum()) - X_WF.z
    return np.c_[F[k], z]


def test_pose2_algebra():
    a, b = Pose2(1.0, 2.0, 0.5, 0.1), Pose2(-0.3, 0.7, -1.2, 0.05)
    p = np.array([[0.4, -0.2, 0.3], [2.0, 1.0, -0.1]])
    assert np.allclose(a.compose(b).apply(p), a.apply(b.apply(p)))
    assert np.allclose(a.inverse().apply(a.apply(p)), p)
    assert a.compose(a.inverse()).distance(Pose2()) == pytest.approx((0.0, 0.0), abs=1e-12)


@pytest.mark.timeout(120)
def test_overlapping_maps_give_the_relative_pose_and_disjoint_ones_none(yard):
    rng = np.random.default_rng(0)
    X_WF = Pose2(6.0, 4.5, 0.6, 0.1)  # the teammate's frame in the robot's: 34 deg, 7.5 m
    own = _view_W(yard, (3.0, 3.0), 3.0, rng)
    theirs = _view_F(yard, (6.0, 5.0), 3.0, X_WF, rng)  # 3 m discs 3.6 m apart: a lens
    found, res = search_relative_pose(own, theirs, FrameSearchParams())
    assert found is not None, res
    dm, dyaw = found.distance(X_WF)
    assert dm < 0.02 and dyaw < np.deg2rad(0.5) and abs(found.z - X_WF.z) < 0.01
    # far apart (7.6 m between 2.8 m discs): no common ground, no pose
    found, why = search_relative_pose(
        _view_W(yard, (2.5, 2.5), 2.8, rng), _view_F(yard, (9.5, 7.5), 2.8, X_WF, rng),
        FrameSearchParams(),
    )  # fmt: skip
    assert found is None and isinstance(why, str)


@pytest.mark.timeout(120)
def test_a_teammate_frame_is_accepted_only_once_confirmed(yard):
    rng = np.random.default_rng(1)
    X_WF = Pose2(6.0, 4.5, 0.6, 0.1)
    own = _view_W(yard, (3.0, 3.0), 3.2, rng)
    tf = TeammateFrame()
    prm = FrameSearchParams(attempt_period_s=1.0)
    tf.add(_view_F(yard, (6.0, 5.0), 2.8, X_WF, rng), RES)
    assert not tf.attempt(own, 0.0, prm) and tf.X_WF is None and tf.candidate is not None
    assert not tf.attempt(own, 0.5, prm) and tf.attempts == 1  # not due yet
    tf.add(_view_F(yard, (5.5, 5.0), 3.0, X_WF, rng), RES)  # more of its map
    assert tf.attempt(own, 1.0, prm) and tf.X_WF is not None
    dm, dyaw = tf.X_WF.distance(X_WF)
    assert dm < 0.02 and dyaw < np.deg2rad(0.5)


@pytest.mark.timeout(60)
def test_a_framed_map_is_the_map_on_the_frame_s_lattice():
    from hexdrake.mapping.elevation_map import ElevationMap

    m = ElevationMap()
    res = m.params.resolution
    g = (np.arange(-40, 40) + 0.5) * res
    X, Y = np.meshgrid(g, g, indexing="ij")
    pts = np.c_[X.ravel(), Y.ravel(), 0.1 * X.ravel() + 0.05 * Y.ravel()]  # a tilted plane
    m.insert_fused(pts, np.full(len(pts), 1e-4))
    X_WF = Pose2(0.5, -0.3, 0.7, 0.2)
    fm = FramedMap(m, X_WF)
    T = m.params.tile_cells
    coords, elev, var, cls, vis = fm.read_tiles(-2, -2, 4, 4)
    assert len(coords)
    k, a, b = np.nonzero(np.isfinite(elev))
    c_F = np.c_[(coords[k, 0] * T + a + 0.5) * res, (coords[k, 1] * T + b + 0.5) * res]
    c_W = X_WF.apply(c_F)
    inside = np.all(np.abs(c_W) < 40 * res - res, axis=1)
    # each F cell holds the height of the W cell its centre falls in, less the frame's z
    want = 0.1 * c_W[:, 0] + 0.05 * c_W[:, 1] - X_WF.z
    assert np.allclose(elev[k, a, b][inside], want[inside], atol=0.1 * res + 0.05 * res + 1e-3)
    # every F cell whose centre lies well inside the known square is known (no holes)
    idx = np.arange(-2 * T, 2 * T)
    FI, FJ = np.meshgrid(idx, idx, indexing="ij")
    W = X_WF.apply(np.c_[(FI.ravel() + 0.5) * res, (FJ.ravel() + 0.5) * res])
    deep = np.all(np.abs(W) < 40 * res - 2 * res, axis=1)
    known = {(int(i), int(j)) for i, j in zip(coords[k, 0] * T + a, coords[k, 1] * T + b,
                                              strict=True)}  # fmt: skip
    assert deep.sum() > 1000
    assert all((int(i), int(j)) in known for i, j in zip(FI.ravel()[deep], FJ.ravel()[deep],
                                                         strict=True))  # fmt: skip
    assert np.allclose(fm.waypoints.reshape(-1, 2), X_WF.inverse().apply(np.asarray(
        m.waypoints, float).reshape(-1, 2)))  # fmt: skip
    # a window of the whole world (a team shares it: 600 x 600 tiles, 23 M cells if gridded
    # densely) reads the same tiles where it overlaps the small one, and no tile beyond the
    # known square's (rotated) reach; an empty map reads nothing
    big = fm.read_tiles(-300, -300, 600, 600)
    key = {(int(i), int(j)): n for n, (i, j) in enumerate(big[0])}
    assert len(big[0]) > len(coords)
    for n, (i, j) in enumerate(coords):
        b = key[(int(i), int(j))]
        for A, B in zip((elev, var, cls, vis), big[1:], strict=True):
            assert np.array_equal(A[n], B[b], equal_nan=A.dtype.kind == "f")
    reach = (40 * res + 0.6 * T * res) * np.sqrt(2) + np.hypot(0.5, 0.3)  # m from F's origin
    centres = (big[0] + 0.5) * T * res
    assert np.all(np.linalg.norm(centres, axis=1) < reach)
    assert len(FramedMap(ElevationMap(), X_WF).read_tiles(-300, -300, 600, 600)[0]) == 0


def _yard_map(hf, centre, radius):
    """An ElevationMap (world frame) holding the yard's heights within radius of centre."""
    from hexdrake.mapping.elevation_map import ElevationMap

    m = ElevationMap()
    res = m.params.resolution
    g = (np.arange(int(12 / res)) + 0.5) * res
    X, Y = np.meshgrid(g, g[: int(10 / res)], indexing="ij")
    X, Y = X.ravel(), Y.ravel()
    k = np.hypot(X - centre[0], Y - centre[1]) < radius
    pts = np.c_[X[k], Y[k], hf.height_at(X[k], Y[k])]
    m.insert_fused(pts, np.full(len(pts), 1e-4))
    return m


@pytest.mark.timeout(240)
def test_unknown_start_poses_the_merge_waits_for_the_registered_frame(yard):
    """Robot b speaks in its own start frame (yaw 0.6 rad, 7.5 m off in the world); robot a
    knows nothing of it. b's map updates reach a and wait: no tile to merge, b not among a's
    teammates. Registration attempts (every 5 s) find b's frame, the second confirms it; then
    the waiting tiles come out moved into a's frame, and merged they hold the yard's heights."""
    from hexdrake.sharing import SharingParams
    from hexdrake.team.comms import TeamComms
    from hexdrake.team.merge import merge_received
    from hexdrake.team.params import MultiConfig

    multi = MultiConfig(known_start_poses=False)
    fa, fb = Pose2(3.0, 3.0, 0.0, 0.0), Pose2(6.0, 4.5, 0.6, 0.1)
    ma, mb = _yard_map(yard, (3.0, 3.0), 3.0), _yard_map(yard, (6.0, 5.0), 3.0)
    T = ma.params.tile_cells
    ca = TeamComms("a", ["a", "b"], multi, SharingParams(), RES, T, frame=fa)
    cb = TeamComms("b", ["a", "b"], multi, SharingParams(), RES, T, frame=fb)
    sa, sb = ca.initial_state(), cb.initial_state()
    p_a, p_b = np.array([3.0, 3.0, 0.1]), np.array([6.0, 5.0, 0.1])
    merged, t = [], 0.0
    while t < 30.0 and not merged:
        out = cb.send(sb, t, mb, p_b, np.array([7.0, 6.0]), np.array([[6.0, 5.0], [7.0, 6.0]]))
        got = ca.receive(sa, out, t + 0.05)
        cb.receive(sb, ca.send(sa, t, ma, p_a, np.full(2, np.nan)), t + 0.05)
        assert got == []  # nothing merges before the frame is found
        if sa.frames["b"].X_WF is None:
            assert len(ca.teammates_now(sa, t)) == 0 and len(ca.claims_now(sa, t)) == 0
        merged = ca.register(sa, ma, p_a, t + 0.1)
        t += 0.1
    tf = sa.frames["b"]
    assert tf.X_WF is not None and tf.attempts >= 2, tf.reason
    # b hears a, listed before it, whose frame it has not looked for: b holds (pending 1);
    # a yields to nobody
    assert cb.pending_higher(sb, t) == 1 and ca.pending_higher(sa, t) == 0
    dm, dyaw = tf.X_WF.distance(fb)  # a's frame is the world here: b's frame in W
    assert dm < 0.03 and dyaw < np.deg2rad(0.5)
    # b's position and claim now reach a, in a's (the world) frame
    t += 0.3
    ca.receive(sa, cb.send(sb, t, mb, p_b, np.array([7.0, 6.0])), t + 0.05)
    mates = ca.teammates_now(sa, t + 0.1)
    assert len(mates) == 1 and np.linalg.norm(mates[0, :2] - p_b[:2]) < 0.05
    assert np.linalg.norm(ca.claims_now(sa, t + 0.1)[0] - [7.0, 6.0]) < 0.05
    # the waiting tiles, merged into a's map, hold the yard's heights where a knew nothing
    filled = sum(merge_received(ma, rt.q, rt.height_step, None, rt.X) for rt in merged)
    assert filled > 1000
    L = ma.dense_all()
    ii, jj = np.nonzero(np.isfinite(L.elevation))
    c = L.index_to_world(np.c_[ii, jj])
    new = np.hypot(c[:, 0] - 3.0, c[:, 1] - 3.0) > 3.2  # b's part only
    err = L.elevation[ii[new], jj[new]] - yard.height_at(c[new, 0], c[new, 1])
    assert new.sum() > 1000 and np.median(np.abs(err)) < 0.01
