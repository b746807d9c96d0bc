"""Mines have roofs (issue 12): the roof grid of a scenario (terrain.ceiling), its geometry, and
the map's floor + clearance layers (mapping.min_clearance, mapping.max_height_above_robot)."""

import math

import numpy as np
import pytest

from hexdrake.mapping import ElevationMap, MapParams
from hexdrake.mapping.layers import CellClass

BEAMS = {"fits": (1.0, 1.10), "too_low": (2.5, 0.35), "just_above": (4.0, 0.52),
         "above_height_within_margin": (5.5, 0.48)}  # fmt: skip  # x of the beam, underside z
BEAM_WIDTH, BEAM_DEPTH = 0.3, 0.1  # m along x, thickness
RES = 0.05
BASE = np.array([0.5, 1.0, 0.09])  # the robot's base frame origin (its axle line, 9 cm up)


def corridor_cloud(step: float = 0.02) -> np.ndarray:
    """A corridor floor (z = 0) x in [0, 7], y in [0, 2], and four beams across it, each a
    slab [x, x + 0.3] x [0, 2] from its underside z up by 0.1 m, sampled every `step` m (the
    floor under a beam too: a LIDAR sees it from the side)."""
    x, y = np.meshgrid(np.arange(0, 7, step) + step / 2, np.arange(0, 2, step) + step / 2)
    floor = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    parts = [floor]
    for x0, z0 in BEAMS.values():
        bx, by = np.meshgrid(np.arange(x0, x0 + BEAM_WIDTH, step) + step / 2,
                             np.arange(0, 2, step) + step / 2)  # fmt: skip
        for z in (z0, z0 + BEAM_DEPTH):
            parts.append(np.c_[bx.ravel(), by.ravel(), np.full(bx.size, z)])
    return np.vstack(parts)


def classes_under_beams(m: ElevationMap) -> dict:
    m.process(BASE, full=True, visit=False)
    layers = m.dense(0.0, 0.0, 7.0, 2.0)
    out = {}
    j = int(math.floor((1.0 - layers.origin[1]) / RES))
    for name, (x0, _) in BEAMS.items():
        i0 = int(round((x0 - layers.origin[0]) / RES))
        cells = layers.cell_class[i0 : i0 + int(round(BEAM_WIDTH / RES)), j]
        out[name] = {CellClass(int(c)) for c in cells}  # the classes of the cells under it
        out[name + "_z"] = layers.elevation[i0 : i0 + int(round(BEAM_WIDTH / RES)), j]
    return out


def roof_params(**kw) -> MapParams:
    base = dict(resolution=RES, max_step=0.10, robot_radius=0.05, sensor_range=10.0,
                window_size=20.0, slope_filter=False, min_clearance=0.50,
                max_height_above_robot=1.5, floor_cut_slope=0.05)  # fmt: skip
    base.update(kw)
    return MapParams(**base)


@pytest.mark.timeout(60)
def test_a_height_cut_alone_keeps_a_roof_the_robot_fits_under_as_a_step():
    m = ElevationMap(roof_params(min_clearance=0.0, max_height_above_robot=0.0))
    m.insert(corridor_cloud(), BASE + [0.25, 0.0, 0.30], robot_position_W=BASE)
    c = classes_under_beams(m)
    assert c["fits_z"] == pytest.approx(1.2)  # the 1.1 m beam's top as the floor
    assert CellClass.UNTRAVERSABLE in c["fits"]  # a 1.2 m step across the corridor


@pytest.mark.timeout(60)
@pytest.mark.parametrize("fused", [False, True])
def test_the_clearance_layer_passes_under_a_beam_the_robot_fits_under_only(fused):
    """min_clearance 0.50 m (the tracked robot's 0.45 m and a 5 cm margin): under 1.10 and 0.52
    m the floor is traversable, under 0.35 (below the floor cut's reach: a roof) and 0.48 m
    (above the robot's height, inside its margin) it is not. `fused`: the same cloud through
    insert_fused (the SLAM back end's re-fusion, no robot position: split at the first vertical
    gap of min_clearance)."""
    m = ElevationMap(roof_params())
    pts = corridor_cloud()
    if fused:
        m.insert_fused(pts, np.full(len(pts), 1e-4))
    else:
        m.insert(pts, BASE + [0.25, 0.0, 0.30], robot_position_W=BASE)
    c = classes_under_beams(m)
    assert c["fits"] == {CellClass.TRAVERSABLE}
    assert c["just_above"] == {CellClass.TRAVERSABLE}
    if not fused:
        assert c["too_low"] == {CellClass.UNTRAVERSABLE}
        assert c["above_height_within_margin"] == {CellClass.UNTRAVERSABLE}
        layers = m.dense(0.0, 0.0, 7.0, 2.0)
        assert np.nanmax(np.abs(layers.elevation)) < 1e-6  # the floor everywhere, no beam in it
    else:  # no gap of 0.5 m under the 0.35 and 0.48 m beams: they are blocks, edged by steps
        assert c["too_low_z"] == pytest.approx(0.45)
        assert c["above_height_within_margin_z"] == pytest.approx(0.58)
        assert CellClass.UNTRAVERSABLE in c["too_low"]
        assert CellClass.UNTRAVERSABLE in c["above_height_within_margin"]


@pytest.mark.timeout(60)
def test_points_far_above_the_robot_are_ignored():
    m = ElevationMap(roof_params(max_height_above_robot=1.0))
    m.insert(corridor_cloud(), BASE + [0.25, 0.0, 0.30], robot_position_W=BASE)
    c = classes_under_beams(m)
    assert c["fits"] == {CellClass.TRAVERSABLE}  # 1.01 m above the base: never seen
    assert c["fits_z"] == pytest.approx(0.0)
    assert c["too_low"] == {CellClass.UNTRAVERSABLE}


ROOFED = """
name: roofed-room
terrain:
  heightfield: floor.npy
  ceiling: ceiling.npy
  resolution: 0.05
robot: {platform: tracked, start: [1.0, 1.0, 0.0]}
mapping: {sensor_range: 5.0}
simulation: {fidelity: kinematic}
"""


def roofed_room(tmp_path, roof=None, shape=(80, 60)):
    """4 x 3 m room (2 m walls one sample thick), a roof at 1.5 m (and a strip at 0.4 m
    over x in [2.5, 3.0]) unless `roof` is given; the scenario loads both files."""
    h = np.zeros(shape)
    h[0, :] = h[-1, :] = h[:, 0] = h[:, -1] = 2.0
    c = np.full(shape, 1.5) if roof is None else roof
    if roof is None:
        c[50:60, :] = 0.4
        c[h >= 1.5] = np.nan  # over the walls: the rock itself
    np.save(tmp_path / "floor.npy", h)
    np.save(tmp_path / "ceiling.npy", c)
    (tmp_path / "s.yaml").write_text(ROOFED)
    return tmp_path / "s.yaml", h, c


@pytest.mark.timeout(60)
def test_a_ceiling_on_another_lattice_or_below_the_floor_is_refused(tmp_path):
    from hexdrake.scenarios import load_scenario
    from hexdrake.terrain.generators import make_terrain

    path, h, _ = roofed_room(tmp_path, roof=np.full((80, 59), 1.5))
    s = load_scenario(str(path))
    with pytest.raises(ValueError, match=r"shape \(80, 59\), but the heightfield's lattice is "
                                         r"\(80, 60\)"):  # fmt: skip
        make_terrain(s.terrain, s.base_dir)
    roof = np.full((80, 60), 2.5)  # over the 2 m walls too
    roof[10, 20] = -0.1
    roofed_room(tmp_path, roof=roof)
    with pytest.raises(ValueError, match=r"sample \(10, 20\) is -0.1 m, at or below the floor"):
        make_terrain(s.terrain, s.base_dir)
    (tmp_path / "ceiling.npy").unlink()
    with pytest.raises(ValueError, match="terrain.ceiling file not found"):
        make_terrain(s.terrain, s.base_dir)


@pytest.mark.timeout(60)
def test_the_roof_meshes_are_the_ceiling_grid_turned_upside_down(tmp_path):
    from pydrake.geometry import SceneGraph
    from pydrake.multibody.plant import MultibodyPlant

    from hexdrake.diagrams.world import add_world, roof_heightfield
    from hexdrake.scenarios import load_scenario

    path, h, c = roofed_room(tmp_path)
    s = load_scenario(str(path))
    scene_graph = SceneGraph()
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    hf = add_world(plant, s)
    assert np.array_equal(hf.ceiling, c, equal_nan=True)
    inspector = scene_graph.model_inspector()
    names = [inspector.GetName(g) for g in plant.GetCollisionGeometriesForBody(plant.world_body())]
    assert any("roof_collision" in n for n in names) and any(
        "terrain_collision" in n for n in names
    )
    r = roof_heightfield(hf)
    # (x, y, z) of the roof heightfield, turned by pi about x, is (x, -y, -z): its surface
    # over (x, -y) is the ceiling over (x, y)
    x, y = np.meshgrid(np.arange(0.07, 3.9, 0.1), np.arange(0.07, 2.9, 0.1), indexing="ij")
    roof_z = -r.height_at(x.ravel(), -y.ravel())
    expect = hf.ceiling[(x.ravel() / 0.05).astype(int), (y.ravel() / 0.05).astype(int)]
    ok = np.isfinite(expect)
    assert roof_z[ok] == pytest.approx(expect[ok])


@pytest.mark.timeout(60)
def test_the_truth_counts_a_roof_the_robot_does_not_fit_under_as_untraversable(tmp_path):
    from hexdrake.evaluation.exploration import truth_grid
    from hexdrake.scenarios import load_scenario
    from hexdrake.terrain.generators import make_terrain

    path, _, _ = roofed_room(tmp_path)
    s = load_scenario(str(path))
    assert s.mapping.min_clearance == pytest.approx(0.50)  # the tracked robot's 0.45 + 0.05
    hf = make_terrain(s.terrain, s.base_dir)
    t = truth_grid(hf, 0.15, 0.10, min_clearance=s.mapping.min_clearance)
    i_low = int(2.75 / 0.15)  # under the 0.4 m strip (x 2.5-3.0)
    i_high = int(1.5 / 0.15)
    j = int(1.5 / 0.15)
    assert not t.traversable[i_low, j] and t.traversable[i_high, j]
    t0 = truth_grid(hf, 0.15, 0.10)  # no clearance rule: the floor alone
    assert t0.traversable[i_low, j]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("slope, traversable", [(0.0, False), (0.05, True)])
def test_a_floor_rising_ahead_stays_floor_with_the_cut_rising_too(slope, traversable):
    """A drift rising 3 % with its roof 2 m above: 8-9 m ahead the floor is 0.24-0.27 m above
    the robot's floor, above a level cut (base + max_step = 0.19 m) but below one rising 5 cm/m."""
    x, y = np.meshgrid(np.arange(0, 10, 0.02) + 0.01, np.arange(0, 2, 0.02) + 0.01)
    floor = np.c_[x.ravel(), y.ravel(), 0.03 * x.ravel()]
    roof = floor + [0.0, 0.0, 2.0]
    m = ElevationMap(roof_params(floor_cut_slope=slope))
    base = np.array([0.5, 1.0, 0.015 + 0.09])
    m.insert(np.vstack([floor, roof]), base + [0.25, 0.0, 0.30], robot_position_W=base)
    m.process(base, full=True, visit=False)
    layers = m.dense(0.0, 0.0, 10.0, 2.0)
    far = layers.cell_class[int(8.5 / RES) : int(9.5 / RES), int(0.8 / RES) : int(1.2 / RES)]
    assert np.all(far == CellClass.TRAVERSABLE) == traversable
