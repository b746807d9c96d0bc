"""Pure tests of hexdrake.terrain: the Heightfield type, .npy loading, the generators' feature
sizes and reproducibility, and the meshes (triangle heights equal height_at, normals, caching)."""

import json

import numpy as np
import pytest
from scipy import ndimage

from hexdrake.terrain.config import TerrainConfig
from hexdrake.terrain.generators import KINDS, make_terrain
from hexdrake.terrain.heightfield import Heightfield, Surface
from hexdrake.terrain.mesh import MeshParams, export_terrain, merge_rectangles, tile_mesh
from hexdrake.terrain.textures import make_texture, read_png, write_png

# ----------------------------------------------------------------------------- Heightfield


def test_height_at_is_piecewise_constant_with_half_open_samples():
    H = np.array([[0.0, 0.1, 0.2], [0.3, 0.4, 0.5]])
    hf = Heightfield(H, 0.5, [1.0, -1.0])
    assert hf.extent == (1.0, -1.0, 2.0, 0.5)
    # Sample [i, j] covers [1 + 0.5 i, 1 + 0.5 (i + 1)) x [-1 + 0.5 j, ...).
    assert hf.height_at(1.0, -1.0) == 0.0
    assert hf.height_at(1.49, -0.51) == 0.0
    assert hf.height_at(1.5, -1.0) == 0.3  # the boundary belongs to the higher index
    assert hf.height_at(1.0, -0.5) == 0.1
    assert hf.height_at(1.99, 0.49) == 0.5
    x = np.array([[1.1, 1.6], [1.2, 1.7]])
    y = np.array([[-0.9, -0.4], [0.1, 0.2]])
    np.testing.assert_array_equal(hf.height_at(x, y), [[0.0, 0.4], [0.2, 0.5]])
    assert np.isnan(hf.height_at(0.9, 0.0))
    assert hf.height_at(0.9, -0.4, fill=None) == 0.1  # clamped to the edge sample
    assert hf.height_at(5.0, 5.0, fill=-1.0) == -1.0
    assert hf.surface.dtype == np.uint8 and np.all(hf.surface == Surface.FLOOR)


@pytest.mark.parametrize(
    "heights, match",
    [
        (np.zeros(5), "2-D"),
        (np.zeros((3, 3, 3)), "2-D"),
        (np.zeros((3, 3), dtype=int), "floating-point"),
        (np.array([[0.0, np.nan], [0.0, 0.0]]), r"finite.*\(0, 1\)"),
        (np.zeros((1, 5)), "at least 2 x 2"),
    ],
)
def test_heightfield_rejects_bad_arrays(heights, match):
    with pytest.raises(ValueError, match=match):
        Heightfield(heights, 0.1)


def test_heightfield_rejects_bad_resolution_origin_surface():
    with pytest.raises(ValueError, match="resolution"):
        Heightfield(np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match="origin"):
        Heightfield(np.zeros((3, 3)), 0.1, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="surface has shape"):
        Heightfield(np.zeros((3, 3)), 0.1, surface=np.zeros((2, 3), np.uint8))
    with pytest.raises(ValueError, match="Surface kinds"):
        Heightfield(np.zeros((3, 3)), 0.1, surface=np.full((3, 3), 99))


def test_from_npy_loads_and_names_bad_files(tmp_path):
    good = tmp_path / "good.npy"
    H = np.random.default_rng(0).random((7, 5)) * 0.1
    np.save(good, H)
    hf = Heightfield.from_npy(good, 0.05, [1.0, 2.0], surface="grass")
    np.testing.assert_array_equal(hf.heights, H)
    assert np.all(hf.surface == Surface.GRASS)
    assert hf.height_at(1.0 + 6 * 0.05 + 0.01, 2.0 + 4 * 0.05 + 0.01) == H[6, 4]

    cases = {
        "three_d.npy": (np.zeros((3, 3, 2)), "2-D.*3-D"),
        "nan.npy": (np.where(np.eye(4) > 0, np.nan, 0.0), r"NaN.*\(0, 0\)"),
        "ints.npy": (np.zeros((4, 4), dtype=np.int32), "float.*int32"),
        "bools.npy": (np.zeros((4, 4), dtype=bool), "float.*bool"),
        "objects.npy": (np.array([[None, 1.0], [2.0, 3.0]], dtype=object), "not a plain"),
    }
    for name, (arr, match) in cases.items():
        p = tmp_path / name
        np.save(p, arr, allow_pickle=True)
        with pytest.raises(ValueError, match=match) as e:
            Heightfield.from_npy(p, 0.05)
        assert name in str(e.value)
    junk = tmp_path / "junk.npy"
    junk.write_text("not numpy at all")
    with pytest.raises(ValueError, match="junk.npy"):
        Heightfield.from_npy(junk, 0.05)
    with pytest.raises(ValueError, match="not found"):
        Heightfield.from_npy(tmp_path / "missing.npy", 0.05)
    with pytest.raises(ValueError, match="unknown surface kind 'lava'"):
        Heightfield.from_npy(good, 0.05, surface="lava")


def test_make_terrain_from_file_resolves_relative_to_base_dir(tmp_path):
    np.save(tmp_path / "heights.npy", np.full((10, 8), 0.2))
    cfg = TerrainConfig(kind="", heightfield="heights.npy", resolution=0.1, origin=[-1.0, 0.0])
    hf = make_terrain(cfg, base_dir=str(tmp_path))
    assert hf.shape == (10, 8) and hf.extent == (-1.0, 0.0, 0.0, 0.8)
    assert np.all(hf.surface == Surface.ROCK)
    with pytest.raises(ValueError, match="terrain.kind must be one of"):
        make_terrain(TerrainConfig(kind="moon"))


# ----------------------------------------------------------------------------- generators

SMALL = [6.0, 6.0]


@pytest.mark.parametrize("kind", KINDS)
def test_generators_are_reproducible_by_seed(kind):
    a = make_terrain(TerrainConfig(kind=kind, size=SMALL, seed=3, origin=[-3.0, -3.0]))
    b = make_terrain(TerrainConfig(kind=kind, size=SMALL, seed=3, origin=[-3.0, -3.0]))
    c = make_terrain(TerrainConfig(kind=kind, size=SMALL, seed=4, origin=[-3.0, -3.0]))
    np.testing.assert_array_equal(a.heights, b.heights)
    np.testing.assert_array_equal(a.surface, b.surface)
    assert a.start_hint == b.start_hint
    assert a.shape == (240, 240) and a.extent == (-3.0, -3.0, 3.0, 3.0)
    if kind not in ("flat", "ramp"):  # the ramp has no random part
        assert not np.array_equal(a.heights, c.heights)
    # The start hint lies on level, free ground: no step above 3 cm within 0.3 m.
    x, y, _ = a.start_hint
    xs, ys = np.meshgrid(np.linspace(-0.3, 0.3, 25), np.linspace(-0.3, 0.3, 25))
    inside = xs**2 + ys**2 <= 0.09
    z = a.height_at(x + xs[inside], y + ys[inside])
    assert np.all(np.isfinite(z)) and z.max() - z.min() <= 0.03, kind


def test_blocks_have_the_thesis_heights_on_a_flat_floor():
    cfg = TerrainConfig(kind="blocks", size=SMALL, seed=0)
    hf = make_terrain(cfg)
    p = cfg.blocks
    h, s = hf.heights, hf.surface
    block = h > 0
    assert np.all(h[~block] == 0.0) and np.all(s[~block] == Surface.FLOOR)
    assert np.all(s[block] == Surface.WOOD)
    assert h[block].min() >= p.height_min and h[block].max() <= p.height_max
    assert len(np.unique(h[block])) > 50  # irregular: many different block heights
    assert h[block].max() - h[block].min() > 0.8 * (p.height_max - p.height_min)
    m = int(round(p.margin / cfg.resolution))
    trail = np.zeros_like(block)
    trail[m:-m, m:-m] = True
    assert not np.any(block & ~trail)  # the margin is flat floor
    cover = block[trail].mean()
    assert p.coverage - 0.05 <= cover <= p.coverage + 0.15
    labels, n = ndimage.label(block)
    assert n > 20


def test_corridor_is_one_connected_maze_passable_at_min_passage():
    cfg = TerrainConfig(kind="corridor", size=[12.0, 8.0], seed=2)
    cfg.corridor.obstacles_per_m = 0.6  # many obstacles for the test
    hf = make_terrain(cfg)
    res, p = cfg.resolution, cfg.corridor
    floor = hf.heights == 0.0
    assert np.all(hf.surface[floor] == Surface.FLOOR)
    walls = hf.surface == Surface.WALL
    assert np.all(hf.heights[walls] == cfg.wall_height)
    assert walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()
    obstacles = ~floor & ~walls
    assert obstacles.any()
    oh = hf.heights[obstacles]
    assert oh.min() >= p.obstacle_height[0] and oh.max() <= p.obstacle_height[1]
    # Corridors are `width` wide: the commonest run of floor across a row or column.
    runs = []
    for f in (floor, floor.T):
        edges = np.diff(np.pad(f, ((0, 0), (1, 1))).astype(int), axis=1)
        runs += list(np.nonzero(edges == -1)[1] - np.nonzero(edges == 1)[1])
    assert abs(np.bincount(runs).argmax() * res - p.width) <= res
    # A disc of diameter min_passage can reach all the floor's corridors from the start.
    r = int(np.floor((p.min_passage / 2) / res)) - 1
    eroded = ndimage.binary_erosion(floor, structure=_disk(r))
    labels, n = ndimage.label(eroded)
    assert n == 1
    i, j, _ = hf.index_of(*hf.start_hint[:2])
    assert labels[i, j] == 1


def _free_width_across(floor: np.ndarray, i: int, j: int, axis: int) -> int:
    """Samples of floor in one run through (i, j), across the corridor (along `axis`)."""
    line = floor[i, :] if axis == 1 else floor[:, j]
    k = j if axis == 1 else i
    a = b = k
    while a > 0 and line[a - 1]:
        a -= 1
    while b < len(line) and line[b]:
        b += 1
    return b - a


def test_corridor_narrowings_leave_exactly_min_passage_and_keep_the_seed_s_maze():
    cfg = TerrainConfig(kind="corridor", size=[12.0, 9.0], seed=2)
    cfg.corridor.width, cfg.corridor.pitch = 1.8, 3.0
    before = make_terrain(cfg)
    cfg.corridor.narrowings = 2
    hf = make_terrain(cfg)
    res, p = cfg.resolution, cfg.corridor
    changed = hf.heights != before.heights
    # only the two pairs are new: what was floor became obstacle, nothing else moved
    assert changed.any() and np.all(before.heights[changed] == 0.0)
    assert np.all(hf.heights[changed] >= p.obstacle_height[0])
    labels, n = ndimage.label(changed)
    assert n == 4  # two pairs, one block on each wall
    floor = hf.heights == 0.0
    gaps = []
    for k in range(1, n + 1):
        cells = np.argwhere(labels == k)
        (i0, j0), (i1, j1) = cells.min(0), cells.max(0)
        # a block stands against a wall: the corridor runs along its longer side's axis...
        axis = 1 if (i1 - i0) <= (j1 - j0) else 0
        i, j = (i0 + i1) // 2, (j0 + j1) // 2
        # ...and the floor across the corridor beside the block is min_passage wide
        if axis == 1:
            jj = j1 + 1 if floor[i, min(j1 + 1, floor.shape[1] - 1)] else j0 - 1
            gaps.append(_free_width_across(floor, i, jj, 1) * res)
        else:
            ii = i1 + 1 if floor[min(i1 + 1, floor.shape[0] - 1), j] else i0 - 1
            gaps.append(_free_width_across(floor, ii, j, 0) * res)
    assert gaps == pytest.approx([p.min_passage] * 4, abs=1e-9)
    # a disc of min_passage still reaches the whole maze from the start
    r = int(np.floor((p.min_passage / 2) / res)) - 1
    lab, m = ndimage.label(ndimage.binary_erosion(floor, structure=_disk(r)))
    assert m == 1
    # reproducible, and a maze without room for them says so
    assert np.array_equal(make_terrain(cfg).heights, hf.heights)
    cfg.corridor.narrowings = 50
    with pytest.raises(ValueError, match="narrowings 50: the maze has room for"):
        make_terrain(cfg)
    cfg.corridor.narrowings = -1
    with pytest.raises(ValueError, match="whole number"):
        make_terrain(cfg)


def test_the_basement_holds_the_thesis_s_narrowing():
    from hexdrake.scenarios import load_scenario

    s = load_scenario("basement")
    hf = make_terrain(s.terrain)
    floor = hf.heights == 0.0
    res = hf.resolution
    widths = set()
    for f in (floor, floor.T):  # the floor's runs across every row and column
        edges = np.diff(np.pad(f, ((0, 0), (1, 1))).astype(int), axis=1)
        widths |= set(np.round((np.nonzero(edges == -1)[1] - np.nonzero(edges == 1)[1]) * res, 6))
    assert 0.85 in widths  # the pair's gap
    assert min(w for w in widths if w > 0.5) == pytest.approx(0.85)


def _disk(r):
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return x * x + y * y <= r * r


def test_chimney_panels_have_joints_cracks_and_untraversable_misalignments():
    cfg = TerrainConfig(kind="chimney", size=[10.0, 10.0], seed=1)
    hf = make_terrain(cfg)
    p = cfg.chimney
    concrete = hf.surface == Surface.CONCRETE
    h = hf.heights
    assert np.all(hf.heights[hf.surface == Surface.WALL] >= cfg.wall_height - 1e-9)
    # Steps between neighbouring concrete samples: mostly none, some small (misalignment,
    # joints, cracks), a few above g_max = 8 cm (the panels the robot must avoid, thesis 5.5.2).
    dh = np.abs(np.diff(h, axis=0))[concrete[1:] & concrete[:-1]]
    assert np.mean(dh == 0) > 0.9
    small = (dh > 0) & (dh < 0.08)
    assert small.sum() > 100
    assert np.any(dh >= p.step_height[0])
    assert np.all(dh <= p.step_height[1] * 2 + p.crack_depth + p.joint_depth + 4 * p.offset_std)
    # The chimney: a disc of radius chimney_radius, chimney_height tall.
    tall = h >= p.chimney_height - 1e-6
    area = tall.sum() * cfg.resolution**2
    assert abs(area - np.pi * p.chimney_radius**2) < 0.1 * np.pi * p.chimney_radius**2


def test_yard_grass_unevenness_and_wooden_structure():
    cfg = TerrainConfig(kind="yard", size=[8.0, 8.0], seed=0)
    hf = make_terrain(cfg)
    p = cfg.yard
    grass = hf.surface == Surface.GRASS
    assert 0.5 * p.amplitude < hf.heights[grass].std() < 1.5 * p.amplitude
    q = hf.heights[grass] / p.quantum
    np.testing.assert_allclose(q, np.round(q), atol=1e-6)  # rounded to the quantum
    wood = hf.surface == Surface.WOOD
    area = wood.sum() * cfg.resolution**2
    assert abs(area - np.prod(p.structure_size)) < 0.15 * np.prod(p.structure_size)
    centre = hf.height_at(4.0, 4.0)
    assert centre - np.median(hf.heights[grass]) > 0.5 * p.structure_height
    assert np.all(hf.heights[hf.surface == Surface.WALL] == cfg.wall_height)


def test_tunnel_floor_is_connected_and_enclosed_by_rock():
    cfg = TerrainConfig(kind="tunnel", size=[12.0, 8.0], seed=5)
    hf = make_terrain(cfg)
    p = cfg.tunnel
    assert np.all(hf.surface == Surface.ROCK)
    wall = hf.heights >= cfg.wall_height - 1e-9
    floor = np.abs(hf.heights) <= 4 * p.roughness
    labels, n = ndimage.label(floor)
    i, j, _ = hf.index_of(*hf.start_hint[:2])
    main = labels == labels[i, j]
    assert main.sum() > 0.9 * floor.sum()
    assert 0.15 < floor.mean() < 0.7
    assert wall[0].all() and wall[-1].all() and wall[:, 0].all() and wall[:, -1].all()
    d = ndimage.distance_transform_edt(~wall) * cfg.resolution
    assert d.max() >= p.width[0] / 2 - 2 * cfg.resolution


@pytest.mark.timeout(60)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_small_tunnel_is_one_chamber_around_the_start_or_a_clear_error(seed):
    # 4 x 4 m used to raise a raw IndexError (a 1.5 m segment cannot fit between the margins).
    cfg = TerrainConfig(kind="tunnel", size=[4.0, 4.0], seed=seed)
    hf = make_terrain(cfg)
    floor = np.abs(hf.heights) <= 4 * cfg.tunnel.roughness
    labels, _ = ndimage.label(floor)
    i, j, _ = hf.index_of(*hf.start_hint[:2])
    assert floor[i, j] and (labels == labels[i, j]).sum() == floor.sum()
    # at least a disc of the narrowest tunnel width around the start is floor
    assert floor.mean() * 16.0 >= np.pi * (cfg.tunnel.width[0] / 2) ** 2
    # each side needs 2 * (border 0.15 + widest half-width 1.3 + 0.05) + 0.5 = 3.5 m
    with pytest.raises(ValueError, match=r"each side needs at least 3\.50 m"):
        make_terrain(TerrainConfig(kind="tunnel", size=[3.4, 6.0], seed=seed))


# ----------------------------------------------------------------------------- meshes


def _random_hf(seed=0, shape=(13, 11), levels=4, res=0.1):
    rng = np.random.default_rng(seed)
    H = rng.integers(0, levels, shape) * 0.03
    S = rng.integers(0, 3, shape).astype(np.uint8)
    return Heightfield(H, res, [-0.4, 0.7], S)


def _areas(v, tri):
    a = v[tri]
    return 0.5 * np.linalg.norm(np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]), axis=1)


def test_merge_rectangles_covers_each_sample_once_with_its_label():
    labels = np.random.default_rng(1).integers(0, 3, (17, 9))
    labels[3:9, 2:7] = 5
    rects = merge_rectangles(labels)
    count = np.zeros(labels.shape, int)
    for i0, j0, i1, j1 in rects:
        block = labels[i0:i1, j0:j1]
        assert np.all(block == block[0, 0])
        count[i0:i1, j0:j1] += 1
    assert np.all(count == 1)
    assert len(merge_rectangles(np.zeros((80, 80), int))) == 1


@pytest.mark.parametrize("by_surface", [True, False])
def test_mesh_tops_are_exactly_height_at(by_surface):
    hf = _random_hf()
    n_i, n_j = hf.shape
    m = tile_mesh(hf, 0, n_i, 0, n_j, by_surface=by_surface)
    # Every triangle is wound counter-clockwise about its vertex normal.
    vn = m.normals[m.triangles].mean(axis=1)
    np.testing.assert_allclose(m.face_normals, vn, atol=1e-9)
    top = m.face_normals[:, 2] > 0.5
    assert np.all(m.face_normals[top] == [0.0, 0.0, 1.0])
    # Brute force: the top triangle over each sample centre carries that sample's height.
    xc, yc = hf.sample_centres()
    # Probe points near the sample centres, off the rectangles' diagonals.
    X, Y = np.meshgrid(xc + 0.1234 * hf.resolution, yc + 0.0567 * hf.resolution, indexing="ij")
    tri = m.vertices[m.triangles[top]]
    found = np.full(hf.shape, np.nan)
    hits = np.zeros(hf.shape, int)
    for t in tri:
        a, b, c = t[:, :2]

        def side(p, q, X=X, Y=Y):
            return (q[0] - p[0]) * (Y - p[1]) - (q[1] - p[1]) * (X - p[0])

        inside = (side(a, b) > 0) & (side(b, c) > 0) & (side(c, a) > 0)
        found[inside] = t[0, 2]
        hits += inside
        assert np.all(t[:, 2] == t[0, 2])
    assert np.all(hits == 1)
    np.testing.assert_array_equal(found, hf.heights)
    np.testing.assert_array_equal(hf.height_at(X, Y), found)
    # The tops tile the extent exactly (no holes, no overlaps).
    assert np.isclose(_areas(m.vertices, m.triangles[top]).sum(), n_i * n_j * hf.resolution**2)
    # The vertical faces have the area of all height jumps, the skirt included.
    base = hf.heights.min() - 0.1
    Hp = np.pad(hf.heights, 1, constant_values=base)
    jumps = np.abs(np.diff(Hp[:, 1:-1], axis=0)).sum() + np.abs(np.diff(Hp[1:-1], axis=1)).sum()
    side_area = _areas(m.vertices, m.triangles[~top]).sum()
    assert np.isclose(side_area, jumps * hf.resolution)
    assert np.all(np.abs(m.face_normals[~top, 2]) < 1e-12)


def test_flat_tile_is_two_triangles_with_up_normals():
    hf = make_terrain(TerrainConfig(kind="flat", size=[6.0, 6.0]))
    m = tile_mesh(hf, 80, 160, 80, 160)  # an interior 2 m tile
    assert len(m.triangles) == 2
    np.testing.assert_array_equal(m.normals, np.tile([0.0, 0.0, 1.0], (4, 1)))
    np.testing.assert_array_equal(m.face_normals, [[0.0, 0.0, 1.0]] * 2)
    assert np.all((m.uv >= 0) & (m.uv <= 1))


def test_export_writes_textured_obj_tiles_and_reuses_the_cache(tmp_path):
    hf = _random_hf(shape=(30, 25))
    params = MeshParams(tile_size=1.0, texture_px=128)
    files = export_terrain(hf, tmp_path, params)
    assert len(files.tiles) == 3 * 3 and len(files.collision) == 9 and len(files.visual) == 1
    mtl = (files.folder / "terrain.mtl").read_text()
    total_tris = 0
    for vis in files.visual:
        text = vis.read_text().splitlines()
        nv = sum(line.startswith("v ") for line in text)
        normals = [line.split()[1:] for line in text if line.startswith("vn ")]
        assert len(normals) <= 6  # axis directions only: up and the four sides (skirt down)
        nt = sum(line.startswith("vt ") for line in text)
        faces = [line for line in text if line.startswith("f ")]
        total_tris += len(faces)
        idx = np.array([[int(k) for k in f.replace("/", " ").split()[1:]] for f in faces])
        assert idx.min() >= 1 and idx[:, [0, 3, 6]].max() == nv  # every position is used
        assert idx[:, [1, 4, 7]].max() == nt and idx[:, [2, 5, 8]].max() == len(normals)
        # Parsed back, the tops carry exactly the heights of the samples under them.
        v = np.array([[float(k) for k in line.split()[1:]] for line in text if line[:2] == "v "])
        vn = np.array([[float(k) for k in nrm] for nrm in normals])
        tri = v[idx[:, [0, 3, 6]] - 1]
        up = vn[idx[:, 2] - 1, 2] > 0.5
        c = tri[up].mean(axis=1)
        np.testing.assert_allclose(c[:, 2], hf.height_at(c[:, 0], c[:, 1]), atol=1e-6)
        for line in text:
            if line.startswith("usemtl "):
                assert f"newmtl {line.split()[1]}" in mtl
        uv = np.array([[float(k) for k in line.split()[1:]] for line in text if line[:3] == "vt "])
        assert uv.min() >= 0 and uv.max() <= 1
    for col in files.collision:
        assert col.read_text().count("\nf ") > 0
    assert total_tris == files.triangles_visual
    for name in ("floor", "grass", "concrete"):
        img = read_png(files.folder / f"{name}.png")
        assert img.shape == (128, 128, 3)
    manifest = json.loads((files.folder / "manifest.json").read_text())
    assert manifest["triangles_collision"] == files.triangles_collision
    stamp = files.visual[0].stat().st_mtime_ns
    again = export_terrain(hf, tmp_path, params)
    assert again.folder == files.folder and again.visual[0].stat().st_mtime_ns == stamp
    other = Heightfield(hf.heights + 0.01, hf.resolution, hf.origin, hf.surface)
    assert export_terrain(other, tmp_path, params).folder != files.folder


@pytest.mark.timeout(60)
def test_viewers_get_a_toned_copy_of_the_wall_textures_and_the_cameras_the_originals(tmp_path):
    from hexdrake.terrain.textures import toned

    img = np.array([[[0, 128, 255]]], dtype=np.uint8)
    np.testing.assert_array_equal(toned(img, 0.0), img)
    # 0.3 * x / 255 + 0.7 * grey, back to 0..255
    expected = np.round((0.3 * img / 255.0 + 0.7 * np.array([0.86, 0.85, 0.82])) * 255)
    np.testing.assert_array_equal(toned(img, 0.7), expected.astype(np.uint8))
    with pytest.raises(ValueError, match="strength"):
        toned(img, 1.5)
    S = np.full((20, 20), Surface.FLOOR, dtype=np.uint8)
    S[:, :3] = Surface.WALL
    H = np.where(S == Surface.WALL, 0.5, 0.0)
    files = export_terrain(Heightfield(H, 0.1, [0.0, 0.0], S), tmp_path, MeshParams(texture_px=64))
    (view,) = files.illustration
    assert view.read_text() == files.visual[0].read_text().replace(
        "mtllib terrain.mtl\n", "mtllib terrain_view.mtl\n"
    )
    d = files.folder
    assert "map_Kd wall_view.png" in (d / "terrain_view.mtl").read_text()
    assert "map_Kd wall.png" in (d / "terrain.mtl").read_text()
    np.testing.assert_array_equal(
        read_png(d / "wall_view.png"), toned(read_png(d / "wall.png"), 0.7)
    )
    np.testing.assert_array_equal(read_png(d / "floor_view.png"), read_png(d / "floor.png"))
    # reused from the cache with the same files
    assert export_terrain(Heightfield(H, 0.1, [0.0, 0.0], S), tmp_path,
                          MeshParams(texture_px=64)).illustration == [view]  # fmt: skip


def test_collision_mesh_merges_flat_regions():
    hf = make_terrain(TerrainConfig(kind="corridor", size=[8.0, 8.0], seed=0))
    m_col = tile_mesh(hf, 0, 80, 0, 80, by_surface=False)
    # Far fewer triangles than samples: the flat floor and walls merge into big rectangles.
    assert len(m_col.triangles) < 0.01 * 80 * 80


# ----------------------------------------------------------------------------- textures


def test_png_round_trip(tmp_path):
    img = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    write_png(tmp_path / "x.png", img)
    np.testing.assert_array_equal(read_png(tmp_path / "x.png"), img)
    cv2 = pytest.importorskip("cv2")
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "x.png"))[:, :, ::-1], img)


@pytest.mark.parametrize("kind", list(Surface))
def test_textures_have_orb_features_that_do_not_repeat(kind):
    cv2 = pytest.importorskip("cv2")
    img = make_texture(kind, 512)
    np.testing.assert_array_equal(img, make_texture(kind, 512))
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    orb = cv2.ORB_create(500)
    a, b = gray[:256, :256], gray[256:, 256:]
    ka, da = orb.detectAndCompute(a, None)
    kb, db = orb.detectAndCompute(b, None)
    assert len(ka) >= 200 and len(kb) >= 200, kind
    # Two different patches of one texture must not look alike to a matcher (ratio test) ...
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    good = [m for m, n in bf.knnMatch(da, db, k=2) if m.distance < 0.7 * n.distance]
    assert len(good) < 0.05 * len(ka), kind
    # ... while a patch matches a shifted copy of itself.
    a2 = gray[8:264, 5:261]
    k2, d2 = orb.detectAndCompute(a2, None)
    good_self = [m for m, n in bf.knnMatch(da, d2, k=2) if m.distance < 0.7 * n.distance]
    assert len(good_self) > 0.3 * len(ka), kind


# ----------------------------------------------------------------------------- scenarios


@pytest.mark.timeout(300)
def test_builtin_scenarios_build_their_terrain_with_a_level_start():
    from hexdrake.scenarios import builtin_scenarios, load_scenario

    names = builtin_scenarios()
    assert names
    for name in names:
        s = load_scenario(name)
        hf = make_terrain(s.terrain, s.base_dir)
        x, y, _ = s.robot.start
        xs, ys = np.meshgrid(np.linspace(-0.3, 0.3, 25), np.linspace(-0.3, 0.3, 25))
        z = hf.height_at(x + xs, y + ys)
        assert np.all(np.isfinite(z)), f"{name}: robot start {s.robot.start} near the terrain edge"
        assert z.max() - z.min() <= 0.06, f"{name}: start {s.robot.start} on rough ground"


def test_terrain_section_of_a_scenario_reaches_the_generator_and_mesh():
    from hexdrake.scenarios import load_scenario_text

    s = load_scenario_text(
        "terrain:\n  kind: blocks\n  size: [3.0, 2.0]\n  seed: 7\n"
        "  blocks: {height_max: 0.03, coverage: 0.3}\n  mesh: {tile_size: 1.0, texture_px: 256}\n"
    )
    hf = make_terrain(s.terrain)
    assert hf.shape == (120, 80) and 0 < hf.heights.max() <= 0.03
    assert hf.mesh_params.tile_size == 1.0 and hf.mesh_params.texture_px == 256
    with pytest.raises(ValueError, match=r"terrain.size must be \[x, y\]"):
        make_terrain(TerrainConfig(kind="flat", size=[1.0]))
    with pytest.raises(ValueError, match="coarser resolution"):
        make_terrain(TerrainConfig(kind="flat", size=[1000.0, 1000.0], resolution=0.01))


def _npy_header_only(path, shape, dtype="<f8", version=(1, 0)):
    """A .npy file holding only a header that declares `shape` (no data: nothing big is made)."""
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    with open(path, "wb") as f:
        if version == (1, 0):
            np.lib.format.write_array_header_1_0(f, header)
        else:
            np.lib.format.write_array_header_2_0(f, header)


@pytest.mark.timeout(20)
def test_from_npy_refuses_an_oversized_heightfield_from_its_header(tmp_path):
    from hexdrake.terrain.heightfield import MAX_SAMPLES

    assert MAX_SAMPLES == 25_000_000  # the generators' cap
    for shape, version in (((20000, 20000), (1, 0)), ((200000, 200000), (2, 0))):
        p = tmp_path / "big.npy"
        _npy_header_only(p, shape, version=version)
        assert p.stat().st_size < 200
        with pytest.raises(ValueError, match=f"{shape[0]} x {shape[1]} heights exceed the "
                                             "25000000 samples") as e:  # fmt: skip
            Heightfield.from_npy(p, 0.05)
        assert "big.npy" in str(e.value)
    # a generated terrain past the cap gives the same kind of refusal
    from hexdrake.terrain.config import TerrainConfig
    from hexdrake.terrain.generators import make_terrain

    with pytest.raises(ValueError, match="coarser resolution"):
        make_terrain(TerrainConfig(kind="flat", size=[200.0, 200.0], resolution=0.025))


def test_from_npy_names_a_header_that_promises_more_than_the_file_holds(tmp_path):
    p = tmp_path / "short.npy"
    _npy_header_only(p, (100, 100))
    with open(p, "ab") as f:
        f.write(np.zeros(10).tobytes())
    with pytest.raises(ValueError, match=r"short.npy: truncated.*\(100, 100\)"):
        Heightfield.from_npy(p, 0.05)
    z = tmp_path / "arrays.npz"
    np.savez(z, h=np.zeros((4, 4)))
    with pytest.raises(ValueError, match="arrays.npz: not a plain .npy"):
        Heightfield.from_npy(z, 0.05)


def test_ramp_rises_at_its_slope_to_a_plateau():
    cfg = TerrainConfig(kind="ramp", size=[6.0, 3.0])
    cfg.ramp.slope_deg, cfg.ramp.height, cfg.ramp.walls = 20.0, 0.5, False
    hf = make_terrain(cfg)
    x = np.array([1.0, 2.0, 2.5, 5.0])
    z = hf.height_at(x + 0.0125, np.full(4, 1.5))  # sample centres
    expected = np.clip((x + 0.0125 - 1.5) * np.tan(np.radians(20.0)), 0.0, 0.5)
    np.testing.assert_allclose(z, expected, atol=1e-12)
    assert expected[1] > 0 and 0 < expected[2] < 0.5 and expected[3] == 0.5
    assert hf.start_hint == (0.75, 1.5, 0.0)
    with pytest.raises(ValueError, match="slope_deg"):
        cfg.ramp.slope_deg = 95.0
        make_terrain(cfg)
