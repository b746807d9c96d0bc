"""`hexdrake map show|convert`: a saved map (the Meshcat button's file, explore's map.npz) and the
dense arrays from the command line."""

import numpy as np
import pytest

from hexdrake.cli import main
from hexdrake.mapping import CellClass, ElevationMap, MapParams
from hexdrake.mapping.synthetic import camera_rotation, depth_cloud, rough_height


@pytest.fixture(scope="module")
def saved_map(tmp_path_factory):
    m = ElevationMap(MapParams(resolution=0.05, window_size=6.0))
    R = camera_rotation(0.3, np.radians(30))
    o = np.array([0.2, -0.1, rough_height(0.2, -0.1) + 0.3])
    m.insert(depth_cloud(o, R, n_points=20_000), o, R)
    m.process(o, time=1.5)
    path = tmp_path_factory.mktemp("maps") / "map_t2.hxmap"
    m.save(path)
    return m, path


@pytest.mark.timeout(60)
def test_map_show_counts_what_the_file_holds(saved_map, capsys):
    m, path = saved_map
    assert main(["map", "show", str(path)]) == 0
    out = capsys.readouterr().out
    L = m.dense_all()
    counts = {c: int(np.sum(L.cell_class == c)) for c in CellClass}
    known = sum(n for c, n in counts.items() if c != CellClass.UNKNOWN)
    assert f"{known} cells" in out and f"{len(m.waypoints)}" in out and "1.5 s" in out
    for c in list(CellClass)[1:]:
        assert f"{c.name.lower()}" in out and f"{counts[c]} (" in out
    assert f"({L.shape[0]} x {L.shape[1]} cells)" in out


@pytest.mark.timeout(60)
def test_map_convert_round_trips_and_draws(saved_map, tmp_path, capsys):
    from matplotlib import image

    m, path = saved_map
    assert main(["map", "convert", str(path), str(tmp_path / "copy.hxmap")]) == 0
    again = ElevationMap.load(tmp_path / "copy.hxmap")
    np.testing.assert_array_equal(again.dense_all().cell_class, m.dense_all().cell_class)
    dense = tmp_path / "dense.npz"
    assert main(["map", "convert", str(path), str(dense), "--dense"]) == 0
    L = m.dense_all()
    with np.load(dense, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["cell_class"], L.cell_class)
        np.testing.assert_array_equal(z["elevation"], L.elevation)
        np.testing.assert_array_equal(z["origin"], L.origin)
        assert float(z["resolution"]) == L.resolution
    # the dense arrays are readable too: shown, drawn, but not a map file
    assert main(["map", "show", str(dense), "--png", str(tmp_path / "d.png")]) == 0
    assert image.imread(tmp_path / "d.png").ndim == 3
    capsys.readouterr()
    assert main(["map", "convert", str(dense), str(tmp_path / "x.hxmap")]) == 2
    assert "holds dense layers, not a map" in capsys.readouterr().err
    assert main(["map", "convert", str(path), str(tmp_path / "m.png")]) == 0
    assert image.imread(tmp_path / "m.png").shape[1] > 600
    # never onto its own input (--dense would have replaced the map by its layers), nor into
    # a folder or a missing one
    copy = tmp_path / "copy.hxmap"
    before = copy.read_bytes()
    capsys.readouterr()
    assert main(["map", "convert", "--dense", str(copy), str(copy)]) == 2
    assert "is the input map" in capsys.readouterr().err and copy.read_bytes() == before
    assert main(["map", "convert", str(copy), str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["map", "show", str(copy), "--png", str(tmp_path / "no" / "x.png")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.timeout(60)
def test_map_command_refuses_bad_files_clearly(tmp_path, capsys):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    for name, expect in (
        ("missing.hxmap", "no such map file"),
        ("junk.npz", "not an .npz archive"),
        ("other.npz", "neither a map file"),
    ):
        assert main(["map", "show", str(tmp_path / name)]) == 2
        assert expect in capsys.readouterr().err


def _npy(shape, dtype=np.float32, data=b"") -> bytes:
    """A .npy member: a header declaring `shape`, followed by `data` (not the declared size)."""
    import io

    f = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        f,
        {
            "descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
            "fortran_order": False,
            "shape": shape,
        },  # fmt: skip
    )
    return f.getvalue() + data


@pytest.mark.timeout(60)
def test_dense_layers_are_checked_from_their_headers(tmp_path, capsys):
    """Dense layers whose header declares 200000^2 cells (a 1 kB file; allocating them would
    take 149 GB) or whose members disagree are refused in one line, exit 2, before any array
    is allocated; honest ones round-trip through map show."""
    import zipfile

    def dense(path, grid_shape, full=False, cost_shape=None):
        def member(shape, dtype):
            return _npy(shape, dtype, np.zeros(shape, dtype).tobytes() if full else b"")

        with zipfile.ZipFile(path, "w") as zf:
            for name in ("elevation", "variance", "cost"):
                shape = cost_shape if name == "cost" and cost_shape else grid_shape
                zf.writestr(name + ".npy", member(shape, np.float32))
            zf.writestr("cell_class.npy", member(grid_shape, np.uint8))
            zf.writestr("origin.npy", _npy((2,), np.float64, np.zeros(2).tobytes()))
            zf.writestr("resolution.npy", _npy((), np.float64, np.float64(0.1).tobytes()))

    dense(tmp_path / "huge.npz", (200000, 200000))
    assert (tmp_path / "huge.npz").stat().st_size < 2000
    assert main(["map", "show", str(tmp_path / "huge.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "200000 x 200000 cells, more than" in err[0], err
    dense(tmp_path / "short.npz", (4, 4))  # headers fine, data missing
    assert main(["map", "show", str(tmp_path / "short.npz")]) == 2
    assert "declares" in capsys.readouterr().err
    dense(tmp_path / "odd.npz", (4, 4), True, cost_shape=(4, 5))
    assert main(["map", "show", str(tmp_path / "odd.npz")]) == 2
    assert "cost is (4, 5), the other layers (4, 4)" in capsys.readouterr().err
    with zipfile.ZipFile(tmp_path / "badclass.npz", "w") as zf:  # a class that is none
        for name in ("elevation", "variance", "cost"):
            zf.writestr(name + ".npy", _npy((2, 2), np.float32, np.zeros(4, np.float32).tobytes()))
        zf.writestr("cell_class.npy", _npy((2, 2), np.uint8, bytes([0, 1, 2, 200])))
        zf.writestr("origin.npy", _npy((2,), np.float64, np.zeros(2).tobytes()))
        zf.writestr("resolution.npy", _npy((), np.float64, np.float64(0.1).tobytes()))
    assert main(["map", "show", str(tmp_path / "badclass.npz")]) == 2
    assert "cell_class holds values outside" in capsys.readouterr().err
    dense(tmp_path / "fine.npz", (4, 4), True)
    assert main(["map", "show", str(tmp_path / "fine.npz")]) == 0
    assert "dense layers" in capsys.readouterr().out
