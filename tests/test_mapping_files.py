"""Map files (versioned, atomic, never unpickled) and pictures (Fig. 4 colours, PNG)."""

import json
import zipfile

import numpy as np
import pytest

from hexdrake.mapping import (
    CellClass,
    DenseLayers,
    ElevationMap,
    MapFileError,
    MapParams,
    to_image,
    write_png,
)
from hexdrake.mapping.synthetic import camera_rotation, depth_cloud, rough_height


@pytest.fixture(scope="module")
def built_map() -> ElevationMap:
    m = ElevationMap(MapParams(resolution=0.05, window_size=6.0))
    R = camera_rotation(0.3, np.radians(30))
    o = np.array([0.2, -0.1, rough_height(0.2, -0.1) + 0.3])
    m.insert(depth_cloud(o, R, n_points=20_000), o, R)
    m.process(o, time=1.5)
    return m


def assert_same_map(a: ElevationMap, b: ElevationMap):
    assert a.params == b.params and a.time == b.time
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    La, Lb = a.dense_all(), b.dense_all()
    np.testing.assert_array_equal(La.origin, Lb.origin)
    for name in ("elevation", "variance", "cell_class", "cost"):
        np.testing.assert_array_equal(getattr(La, name), getattr(Lb, name))
    np.testing.assert_array_equal(a.snapshot([0, 0]).layers.cell_class,
                                  b.snapshot([0, 0]).layers.cell_class)  # fmt: skip


def test_round_trip(built_map, tmp_path):
    path = tmp_path / "map.npz"
    built_map.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["map.npz"]  # no temporary left behind
    loaded = ElevationMap.load(path)
    assert_same_map(built_map, loaded)
    assert loaded.waypoints.shape[0] > 0
    built_map.save(path)  # overwriting is atomic too
    assert_same_map(built_map, ElevationMap.load(path))


def test_truncated_file(built_map, tmp_path):
    path = tmp_path / "map.npz"
    built_map.save(path)
    data = path.read_bytes()
    for n in (0, 10, len(data) // 2, len(data) - 30):
        path.write_bytes(data[:n])
        with pytest.raises(MapFileError, match="map.npz"):
            ElevationMap.load(path)


def test_corrupted_file(built_map, tmp_path):
    path = tmp_path / "map.npz"
    built_map.save(path)
    data = bytearray(path.read_bytes())
    for k in range(len(data) // 4, len(data) // 2, 97):
        data[k] ^= 0x5A
    path.write_bytes(bytes(data))
    with pytest.raises(MapFileError):
        ElevationMap.load(path)
    path.write_text("not a map at all")
    with pytest.raises(MapFileError):
        ElevationMap.load(path)


def rewrite(src, dst, **changes):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    for k in [k for k, v in changes.items() if v is None]:
        del arrays[k]
    with open(dst, "wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"version": np.array(2)}, "version 2"),
        ({"magic": np.array("octomap")}, "not a hexdrake map"),
        ({"elevation": None}, "missing"),
        ({"params": np.array(json.dumps({"resolution": 0.05, "evil": 1}))}, "MapParams"),
        ({"params": np.array(json.dumps({"resolution": -1.0}))}, "MapParams.resolution"),
        ({"variance": np.zeros((1, 8, 8), np.float32)}, "variance"),
        ({"cell_class": np.full((1, 2, 2), 9, np.uint8)}, "cell_class"),
        ({"waypoints": np.array([[np.nan, 0.0]])}, "waypoints"),
        ({"tile_coords": np.zeros((3,), np.int32)}, "tile_coords"),
        ({"time": np.array("noon")}, "time|invalid"),
        ({"version": np.array("1")}, "version"),
        ({"params": np.array("[1, 2]")}, "MapParams"),
    ],
)
def test_bad_contents(built_map, tmp_path, changes, match):
    good, bad = tmp_path / "good.npz", tmp_path / "bad.npz"
    built_map.save(good)
    rewrite(good, bad, **changes)
    with pytest.raises(MapFileError, match=match):
        ElevationMap.load(bad)


def test_pickled_content_is_never_loaded(built_map, tmp_path):
    good, bad = tmp_path / "good.npz", tmp_path / "bad.npz"
    built_map.save(good)
    rewrite(good, bad, params=np.array([{"resolution": 0.05}], dtype=object))
    with pytest.raises(MapFileError, match="allow_pickle|pickle"):
        ElevationMap.load(bad)
    assert zipfile.is_zipfile(bad)


def test_missing_file_is_a_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        ElevationMap.load(tmp_path / "nothing.npz")


def test_to_image_colours_and_orientation():
    cls = np.array([[0, 1], [2, 3], [4, 1]], dtype=np.uint8)  # i along x (3), j along y (2)
    z = np.zeros(cls.shape)
    L = DenseLayers(z, z, cls, z, [0.0, 0.0], 1.0)
    img = to_image(L)
    assert img.shape == (2, 3, 3) and img.dtype == np.uint8
    # row 0 is the top (largest y = j 1), column = i
    assert tuple(img[1, 0]) == (255, 255, 255)  # UNKNOWN white at i 0, j 0
    assert tuple(img[0, 0]) == (60, 180, 75)  # TRAVERSABLE green at i 0, j 1
    assert tuple(img[1, 1]) == (220, 30, 30)  # UNTRAVERSABLE red
    assert tuple(img[0, 1]) == (255, 150, 30)  # GROWN orange
    assert tuple(img[1, 2]) == (30, 60, 230)  # FRONTIER blue
    over = to_image(L, waypoints=[[2.5, 1.5]], path=[[0.5, 0.5], [0.5, 1.5]], travelled=None,
                    waypoint_radius=0)  # fmt: skip
    assert tuple(over[0, 2]) == (135, 206, 250)  # waypoint light blue
    assert tuple(over[1, 0]) == tuple(over[0, 0]) == (255, 105, 180)  # path pink
    with pytest.raises(ValueError, match=r"\(K, 2\)"):
        to_image(L, path=[1.0, 2.0])


def test_png_writer(built_map, tmp_path):
    from matplotlib import image as mpimage

    path = tmp_path / "map.png"
    built_map.write_png(path)
    img = mpimage.imread(path)
    L = built_map.dense_all()
    assert img.shape[:2] == (L.shape[1], L.shape[0])
    write_png(tmp_path / "big.png", L, scale=3, waypoints=built_map.waypoints)
    assert mpimage.imread(tmp_path / "big.png").shape[:2] == (3 * L.shape[1], 3 * L.shape[0])
    colours = {tuple(c) for c in built_map.to_image().reshape(-1, 3).tolist()}
    assert (30, 60, 230) in colours and (135, 206, 250) in colours
    assert CellClass.FRONTIER in np.unique(L.cell_class)


def declare_size(path, member: str, size: int) -> None:
    """Patch the uncompressed size that the zip's central directory declares for `member`
    (what zipfile.ZipInfo.file_size reports), leaving the data as it is."""
    data = bytearray(open(path, "rb").read())
    name = member.encode()
    k = data.find(b"PK\x01\x02")
    while k >= 0:
        n = int.from_bytes(data[k + 28 : k + 30], "little")
        if data[k + 46 : k + 46 + n] == name:
            data[k + 24 : k + 28] = size.to_bytes(4, "little")
            open(path, "wb").write(bytes(data))
            return
        k = data.find(b"PK\x01\x02", k + 4)
    raise AssertionError(f"{member} not in {path}")


@pytest.mark.timeout(30)
def test_only_the_named_members_are_read(built_map, tmp_path):
    path = tmp_path / "map.npz"
    built_map.save(path)
    with zipfile.ZipFile(path, "a") as zf:  # an extra member claiming 3 GB is never opened
        zf.writestr("junk.npy", b"\0" * 1000)
    declare_size(path, "junk.npy", 3_000_000_000)
    assert zipfile.ZipFile(path).getinfo("junk.npy").file_size == 3_000_000_000
    assert_same_map(built_map, ElevationMap.load(path))


@pytest.mark.timeout(30)
def test_a_member_declaring_more_than_its_header_is_refused_before_reading(built_map, tmp_path):
    path = tmp_path / "map.npz"
    built_map.save(path)
    declare_size(path, "elevation.npy", 3_000_000_000)
    with pytest.raises(MapFileError, match="elevation declares 3000000000 bytes"):
        ElevationMap.load(path)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("tile_cells", [3000, 100000])
def test_tile_cells_is_bounded_before_anything_is_allocated(built_map, tmp_path, tile_cells):
    import tracemalloc

    good, bad = tmp_path / "good.npz", tmp_path / "bad.npz"
    built_map.save(good)
    params = json.loads(str(np.load(good)["params"]))
    rewrite(good, bad, params=np.array(json.dumps(params | {"tile_cells": tile_cells})))
    tracemalloc.start()
    try:
        with pytest.raises(MapFileError, match=f"tile_cells must be at most 64.*{tile_cells}"):
            ElevationMap.load(bad)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20e6  # one 3000 x 3000 tile pool alone would be 1.4 GB
    with pytest.raises(ValueError, match="tile_cells"):
        ElevationMap(MapParams(tile_cells=tile_cells))


def test_a_map_declaring_more_cells_than_allowed_is_refused(built_map, tmp_path):
    path = tmp_path / "map.npz"
    built_map.save(path)
    n = built_map.tile_count * built_map.params.tile_cells**2
    with pytest.raises(MapFileError, match=f"{n} cells.*max_cells=64"):
        ElevationMap.load(path, max_cells=64)
    assert ElevationMap.load(path, max_cells=n).tile_count == built_map.tile_count
    assert ElevationMap.load(path, max_cells=None).tile_count == built_map.tile_count


@pytest.mark.timeout(30)
def test_a_map_far_from_the_origin_loads_again_and_points_beyond_int32_tiles_are_refused(
    tmp_path,
):
    m = ElevationMap(MapParams(resolution=0.075))  # 8-cell tiles: int32 tiles reach 1.29e9 m
    rng = np.random.default_rng(1)
    o = np.array([1.0e9, -1.0e9, 0.4])
    pts = o + np.column_stack(
        [rng.uniform(0.3, 2.0, 2000), rng.uniform(-1.0, 1.0, 2000), rng.normal(-0.4, 0.01, 2000)]
    )
    assert m.insert(pts, o) > 0
    m.process(o, time=2.0)
    m.save(tmp_path / "far.hxmap")
    assert_same_map(m, ElevationMap.load(tmp_path / "far.hxmap"))
    with pytest.raises(ValueError, match="beyond the map's extent.*int32 tile coordinates"):
        m.insert(pts * 2, o * 2)
    with pytest.raises(ValueError, match="position_W.*beyond the map's extent"):
        m.mark_visited([1.3e9, 0.0])
    bad = tmp_path / "bad.npz"
    rewrite(tmp_path / "far.hxmap", bad,
            tile_coords=np.array([[2**31, 0]] * m.tile_count, dtype=np.int64))  # fmt: skip
    with pytest.raises(MapFileError, match="tile_coords out of range"):
        ElevationMap.load(bad)
