"""Submaps (hexdrake.slam.submap): inverse-variance voxel means, anchor frames, merging, bounded
visit marks, and files that round-trip and refuse what is not a submap."""

import io
import zipfile

import numpy as np
import pytest

from hexdrake.slam.submap import (
    FILE_VERSION,
    Submap,
    SubmapFileError,
    _thin,
    _thin_add,
    _thin_views,
    _thin_views_add,
    load_submap,
    save_submap,
    scan_voxel_sums,
    submap_bytes,
    voxel_keys,
)

pytestmark = pytest.mark.timeout(60)


def _pose(x, y, yaw=0.0, z=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    X = np.eye(4)
    X[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    X[:3, 3] = [x, y, z]
    return X


def test_a_voxel_keeps_the_inverse_variance_mean_of_its_points():
    sm = Submap(0, 0, np.eye(4), 0.1)
    pts = np.array([[0.01, 0.01, 0.02], [0.03, 0.05, 0.06], [0.25, 0.0, 0.0]])
    sigma = np.array([0.01, 0.02, 0.01])
    sm.add_scan(0.0, 0.0, np.eye(4), np.eye(4), pts, sigma)
    w = 1 / sigma[:2] ** 2
    mean = (pts[:2] * w[:, None]).sum(axis=0) / w.sum()
    k = np.argmin(np.linalg.norm(sm.points_A - mean, axis=1))
    assert len(sm) == 2 and np.allclose(sm.points_A[k], mean)
    assert sm.variance[k] == pytest.approx(1 / w.sum())
    # a second scan of the same voxel from elsewhere, in the anchor frame
    X_WB = _pose(1.0, 0.0)
    sm.add_scan(1.0, 1.0, X_WB, np.eye(4), pts[:1] - [1.0, 0.0, 0.0], sigma[:1])
    w2 = np.r_[w, 1 / sigma[0] ** 2]
    p2 = np.vstack([pts[:2], pts[:1]])
    assert np.allclose(sm.points_A[k], (p2 * w2[:, None]).sum(axis=0) / w2.sum())
    assert sm.scans == 2 and sm.s1 == 1.0 and len(sm.path_A) == 2


def test_anchor_frame_and_placement():
    """Points seen from a turned anchor are stored in its frame and come back in the world."""
    A = _pose(2.0, 1.0, np.pi / 2)
    sm = Submap(0, 0, A, 0.05)
    p_W = np.array([[2.5, 1.0, 0.1], [2.0, 2.0, 0.3]])
    p_C = p_W - A[:3, 3]  # camera frame = world axes at the anchor's position
    X_BC = np.linalg.inv(A) @ _pose(*A[:3, 3])  # camera axes aligned with the world
    sm.add_scan(0.0, 0.0, A, X_BC, p_C, np.full(2, 0.01))
    assert np.allclose(np.sort(sm.points_W(A), axis=0), np.sort(p_W, axis=0), atol=1e-9)
    moved = _pose(0.1, 0.0) @ A  # a corrected anchor: every point moves with it
    assert np.allclose(np.sort(sm.points_W(moved), axis=0), np.sort(p_W + [0.1, 0, 0], axis=0))


def test_closed_submaps_are_frozen_and_shared_by_copy():
    sm = Submap(3, 1, np.eye(4), 0.05)
    sm.add_scan(0.0, 0.0, np.eye(4), np.eye(4), np.random.default_rng(0).random((50, 3)),
                np.full(50, 0.01))  # fmt: skip
    op = sm.copy()
    before = sm.points_A.copy()
    op.add_scan(1.0, 0.1, np.eye(4), np.eye(4), np.full((5, 3), 2.0), np.full(5, 0.01))
    assert op is not sm and len(op) == len(sm) + 1 and sm.scans == 1  # the copy went on alone
    assert np.array_equal(sm.points_A, before)
    sm.close()
    assert sm.copy() is sm and not sm.points_A.flags.writeable
    with pytest.raises(ValueError, match="closed"):
        sm.add_scan(1.0, 1.0, np.eye(4), np.eye(4), np.zeros((1, 3)), np.ones(1))


def test_merging_a_revisit_adds_no_voxels_for_the_same_place():
    rng = np.random.default_rng(1)
    floor = np.c_[rng.uniform(0, 2, (4000, 2)), np.zeros(4000)]
    a = Submap(0, 0, np.eye(4), 0.1)
    a.add_scan(0.0, 0.0, np.eye(4), np.eye(4), floor, np.full(len(floor), 0.01))
    a.close()
    B = _pose(0.5, 0.0)  # the same floor seen again from a submap anchored 0.5 m further
    b = Submap(1, 5, B, 0.1)
    b.add_scan(9.0, 9.0, B, np.eye(4), floor[:2000] - [0.5, 0, 0], np.full(2000, 0.01))
    b.close()
    T = np.linalg.solve(a.X_WA, B)
    assert a.overlap(b, T) > 0.95
    m = a.merge(b, T)
    assert m.closed and m.id == 0 and m.node == 0 and m.scans == 2
    assert len(m) == len(a)  # every voxel of b was one of a's
    assert np.all(m.variance <= a.variance + 1e-12)
    assert np.all(np.isclose(m.variance, a.variance) | (m.variance < a.variance))


def test_visit_marks_and_views_stay_bounded_by_area():
    sm = Submap(0, 0, np.eye(4), 0.05)
    X_BC = np.eye(4)
    for k in range(2000):  # walking back and forth over 1 m
        x = 0.5 + 0.5 * np.sin(k / 50)
        sm.add_scan(k * 0.2, k * 0.01, _pose(x, 0.0), X_BC, np.zeros((0, 3)), np.zeros(0))
    assert len(sm.path_A) <= 12  # one per 0.1 m cell
    assert len(sm.views_A) <= 6 * 8


def test_files_round_trip_and_refuse_bad_ones(tmp_path):
    rng = np.random.default_rng(2)
    sm = Submap(4, 2, _pose(1.0, 2.0, 0.3), 0.04, s0=1.0)
    sm.add_scan(0.5, 1.0, _pose(1.0, 2.0, 0.3), np.eye(4), rng.random((300, 3)), np.full(300, 0.01))
    sm.close()
    f = tmp_path / "s.npz"
    save_submap(sm, f)
    from hexdrake.atomic import user_file_mode

    assert f.stat().st_mode & 0o777 == user_file_mode()  # not mkstemp's 0600
    back = load_submap(f)
    assert back.closed and back.id == 4 and back.node == 2 and back.voxel == 0.04
    assert np.allclose(back.points_A, sm.points_A) and np.allclose(back.X_WA, sm.X_WA)
    assert load_submap(submap_bytes(sm)).scans == 1
    data = f.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(SubmapFileError, match="cut.npz"):
        load_submap(tmp_path / "cut.npz")
    # another version
    buf = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(data)) as zin, zipfile.ZipFile(buf, "w") as zout:
        for info in zin.infolist():
            raw = zin.read(info)
            if info.filename == "meta.npy":
                meta = np.lib.format.read_array(io.BytesIO(raw)).tobytes().decode()
                meta = meta.replace(f'"version": {FILE_VERSION}', '"version": 99')
                out = io.BytesIO()
                np.lib.format.write_array(out, np.frombuffer(meta.encode(), np.uint8))
                raw = out.getvalue()
            zout.writestr(info.filename, raw)
    with pytest.raises(SubmapFileError, match="version 99"):
        load_submap(buf.getvalue())
    # an object array (a pickle) in a member: refused, never unpickled
    buf = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(data)) as zin, zipfile.ZipFile(buf, "w") as zout:
        for info in zin.infolist():
            raw = zin.read(info)
            if info.filename == "points_A.npy":
                out = io.BytesIO()
                np.lib.format.write_array(out, np.array([{"x": 1}], dtype=object),
                                          allow_pickle=True)  # fmt: skip
                raw = out.getvalue()
            zout.writestr(info.filename, raw)
    with pytest.raises(SubmapFileError):
        load_submap(buf.getvalue())
    with pytest.raises(SubmapFileError, match="not a"):
        load_submap(b"PK\x05\x06" + b"\0" * 18)


def test_voxel_keys_are_distinct_per_voxel_and_refuse_far_points():
    p = np.array([[0.0, 0.0, 0.0], [0.09, 0.09, 0.09], [-0.01, 0.0, 0.0], [0.0, 0.0, 0.1]])
    k = voxel_keys(p, 0.1)
    assert k[0] == k[1] and len(set(k.tolist())) == 3
    with pytest.raises(ValueError, match="anchor"):
        voxel_keys(np.array([[1e6, 0.0, 0.0]]), 0.1)


@pytest.mark.parametrize("voxel", [0.04, 0.03])
def test_a_scans_voxel_sums_are_the_brute_force_sums(voxel):
    """The compiled grouping (a hash table, then a sort of the distinct keys) against np.unique
    and bincount on a placed cloud, with repeated voxels, points on voxel boundaries (mm-rounded
    at a 3 cm voxel: floor(x / v) and floor(x * (1 / v)) part there), and the far-point
    refusal."""
    rng = np.random.default_rng(4)
    p_C = np.r_[rng.uniform(-1.0, 1.0, (3000, 3)), np.zeros((50, 3))]  # 50 in one voxel
    w = rng.uniform(0.5, 2.0, len(p_C))
    X = _pose(0.3, -0.2, 0.7, 0.25) if voxel == 0.04 else np.eye(4)
    if voxel != 0.04:
        p_C = np.r_[np.round(p_C * 1000.0) / 1000.0, np.arange(-300, 300)[:, None] * [0.03, 0, 0]]
        w = rng.uniform(0.5, 2.0, len(p_C))
    u, sw, swp = scan_voxel_sums(p_C, X, w, voxel)
    p_A = p_C @ X[:3, :3].T + X[:3, 3]
    keys, inv = np.unique(voxel_keys(p_A, voxel), return_inverse=True)
    assert np.array_equal(u, keys) and np.all(np.diff(u) > 0)
    np.testing.assert_allclose(sw, np.bincount(inv, weights=w), rtol=1e-12)
    for d in range(3):
        np.testing.assert_allclose(swp[:, d], np.bincount(inv, weights=p_A[:, d] * w), atol=1e-9)
    assert sw.max() >= 50 * 0.5  # the 50 repeated points share one voxel
    e = scan_voxel_sums(np.zeros((0, 3)), X, np.zeros(0), 0.04)
    assert [len(a) for a in e] == [0, 0, 0]
    with pytest.raises(ValueError, match="beyond"):
        scan_voxel_sums(np.array([[1e6, 0.0, 0.0]]), np.eye(4), np.ones(1), 0.04)


def test_the_incremental_thinning_is_the_batch_thinning():
    """Adding one visit mark or view at a time gives what thinning the whole sequence gives."""
    rng = np.random.default_rng(5)
    path = np.cumsum(rng.normal(0, 0.04, (400, 3)), axis=0)
    got = np.zeros((0, 3))
    for x in path:
        got = _thin_add(got, x)
    assert np.array_equal(got, _thin(path, 0.1))
    ang = rng.uniform(-np.pi, np.pi, 400)
    views = np.c_[rng.uniform(0, 1.5, (400, 2)), np.cos(ang), np.sin(ang), np.arange(400.0)]
    got = np.zeros((0, 5))
    for v in views:
        got = _thin_views_add(got, v)
    assert np.array_equal(got, _thin_views(views)) and len(got) < 400


@pytest.mark.parametrize("voxel", [0.04, 0.03])
def test_trimming_on_several_older_submaps_is_the_brute_force_set_difference(voxel):
    """without_all (bounding box, hash set, compiled) against voxel_keys and np.isin applied
    one older submap after another, in their frames; an empty older submap changes nothing,
    and trimmed on itself a submap keeps nothing."""
    rng = np.random.default_rng(6)
    X_BC = np.eye(4)

    def closed(i, X, n):
        sm = Submap(i, i, X, voxel)
        pts = rng.uniform(-1.0, 1.0, (n, 3))
        if voxel != 0.04:  # on the voxels' boundaries too
            pts[: n // 2] = rng.integers(-33, 33, (n // 2, 3)) * voxel
        sm.add_scan(0.0, 0.0, X, X_BC, pts, np.full(n, 0.01))
        return sm.close()

    new = closed(0, _pose(0.0, 0.0), 6000)
    olds = [closed(1, _pose(0.5, 0.2, 0.3), 5000), closed(2, _pose(-0.8, 0.4, -1.0, 0.1), 5000),
            closed(3, _pose(9.0, 9.0), 3000),  # far off
            closed(4, _pose(0.0, 0.0), 800)]  # fmt: skip  # the same frame: boundaries meet
    pairs = [(o, np.linalg.solve(new.X_WA, o.X_WA)) for o in olds]
    got = new.without_all(pairs)
    p = np.asarray(new.points_A, dtype=np.float64)
    keep = np.ones(len(p), dtype=bool)
    for o, X in pairs:
        T = np.linalg.inv(X)
        mine = voxel_keys(p @ T[:3, :3].T + T[:3, 3], o.voxel)
        keep &= ~np.isin(mine, voxel_keys(np.asarray(o.points_A, dtype=np.float64), o.voxel))
    assert 0 < keep.sum() < len(p)  # some voxels are dropped, some kept
    np.testing.assert_array_equal(np.asarray(got.points_A), np.asarray(new.points_A)[keep])
    assert got.closed and len(new.without(olds[2], pairs[2][1])) == len(new)
    empty = Submap(9, 9, _pose(0.0, 0.0), voxel).close()
    assert len(new.without(empty, np.eye(4))) == len(new)
    assert len(new.without_all([(new, np.eye(4)), *pairs])) == 0  # all dropped by the first
