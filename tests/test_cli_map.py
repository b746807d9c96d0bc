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
