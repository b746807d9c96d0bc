"""Heightfield -> triangle meshes for contact and rendering (the worlds of thesis 5.4-5.6).

The surface is piecewise constant (hexdrake/terrain/heightfield.py): every sample is a flat square
top, joined to its neighbours by vertical faces, and the outer border drops to a skirt. Equal
neighbouring samples are merged into maximal rectangles (greedy meshing, compiled with numba), so
a flat 2 m tile is 2 triangles. The terrain is cut into square tiles, each with a collision mesh
merged on height alone; one textured render mesh (one material per surface kind, vertex normals,
UVs) covers the whole terrain. Files go to a cache folder named by a hash of the content, so reruns reuse them.
"""

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from hexdrake.terrain.config import MeshParams
from hexdrake.terrain.heightfield import Heightfield, Surface

__all__ = ["MeshParams", "TriMesh", "TerrainMeshFiles", "export_terrain", "tile_mesh"]

MESH_VERSION = 5  # bump when the file layout or geometry changes (invalidates caches)
SKIRT_DEPTH = 0.1  # m, how far the outer border face drops below the lowest sample


@dataclass
class TriMesh:
    """Triangles with per-vertex normals and UVs; `material` is the Surface kind per triangle."""

    vertices: np.ndarray  # (N, 3) float, m, world frame
    normals: np.ndarray  # (N, 3) unit
    uv: np.ndarray  # (N, 2) texture coordinates in [0, 1]
    triangles: np.ndarray  # (M, 3) int vertex indices, counter-clockwise seen from outside
    material: np.ndarray  # (M,) uint8 Surface kind

    @property
    def face_normals(self) -> np.ndarray:
        v = self.vertices[self.triangles]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)


@dataclass
class TerrainMeshFiles:
    folder: Path
    visual: list[Path] = field(default_factory=list)  # textured OBJ (one, whole terrain)
    collision: list[Path] = field(default_factory=list)  # untextured OBJ per tile
    tiles: list[tuple[int, int, int, int]] = field(default_factory=list)  # (i0, i1, j0, j1)
    triangles_visual: int = 0
    triangles_collision: int = 0
    # the same mesh for viewers only (illustration role): feature textures toned (VIEW_TONE)
    illustration: list[Path] = field(default_factory=list)


# How far each surface's texture is toned toward grey in the viewers' copy (illustration role):
# the walls' posters and signs feed the visual odometry (perception role, untouched) but would
# drown the map drawn over them in Meshcat.
VIEW_TONE = {Surface.WALL: 0.7}


# ----------------------------------------------------------------------------- merging


@numba.njit(cache=True)
def _greedy_rectangles(labels):  # pragma: no cover - compiled
    """Maximal rectangles of equal labels, scanning rows then growing down: (R, 4) [i0, j0, i1, j1)."""
    n_i, n_j = labels.shape
    done = np.zeros((n_i, n_j), dtype=np.bool_)
    out = np.empty((n_i * n_j, 4), dtype=np.int64)
    r = 0
    for i in range(n_i):
        j = 0
        while j < n_j:
            if done[i, j]:
                j += 1
                continue
            lab = labels[i, j]
            j1 = j + 1
            while j1 < n_j and not done[i, j1] and labels[i, j1] == lab:
                j1 += 1
            i1 = i + 1
            while i1 < n_i:
                ok = True
                for jj in range(j, j1):
                    if done[i1, jj] or labels[i1, jj] != lab:
                        ok = False
                        break
                if not ok:
                    break
                i1 += 1
            for ii in range(i, i1):
                for jj in range(j, j1):
                    done[ii, jj] = True
            out[r, 0] = i
            out[r, 1] = j
            out[r, 2] = i1
            out[r, 3] = j1
            r += 1
            j = j1
    return out[:r]


def merge_rectangles(labels: np.ndarray) -> np.ndarray:
    """(R, 4) int rectangles [i0, j0, i1, j1) covering a 2-D label array, one label each."""
    return _greedy_rectangles(np.ascontiguousarray(labels, dtype=np.int64))


def _label(*arrays) -> np.ndarray:
    """Integer label per sample of the tuple of values (equal tuples, equal labels)."""
    key = np.stack([np.asarray(a, dtype=np.float64).ravel() for a in arrays], axis=1)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    return inv.reshape(np.shape(arrays[0]))


def _runs(key: np.ndarray, active: np.ndarray):
    """Runs along axis 1 of equal key rows where active: (line, start, stop) int arrays."""
    n, m = active.shape
    change = np.ones((n, m), dtype=bool)
    change[:, 1:] = np.any(key[:, 1:] != key[:, :-1], axis=-1) | ~active[:, :-1]
    start = active & change
    stop_next = np.zeros((n, m), dtype=bool)  # run ends after this element
    stop_next[:, :-1] = active[:, :-1] & (change[:, 1:] | ~active[:, 1:])
    stop_next[:, -1] = active[:, -1]
    li, s = np.nonzero(start)
    _, e = np.nonzero(stop_next)
    return li, s, e + 1


# ----------------------------------------------------------------------------- quads


def _tile_quads(hf: Heightfield, i0, i1, j0, j1, by_surface: bool):
    """Quads of one tile: corners (Q, 4, 3) counter-clockwise about the normal (Q, 3), and the
    Surface kind (Q,). Tops of merged rectangles, then vertical faces on the x- and y-lines that
    the tile owns (its lower lines, and the upper ones on the terrain border)."""
    H, S, res = hf.heights, hf.surface, hf.resolution
    n_i, n_j = H.shape
    x0, y0 = hf.origin
    base = H.min() - SKIRT_DEPTH
    corners, normals, kinds = [], [], []

    h = H[i0:i1, j0:j1]
    s = S[i0:i1, j0:j1]
    rect = merge_rectangles(_label(h, s) if by_surface else _label(h))
    ra, rb, rc, rd = rect.T
    xa, xb = x0 + (i0 + ra) * res, x0 + (i0 + rc) * res
    ya, yb = y0 + (j0 + rb) * res, y0 + (j0 + rd) * res
    z = h[ra, rb]
    q = np.stack(
        [
            np.stack([xa, ya, z], -1),
            np.stack([xb, ya, z], -1),
            np.stack([xb, yb, z], -1),
            np.stack([xa, yb, z], -1),
        ],
        axis=1,
    )
    corners.append(q)
    normals.append(np.tile([0.0, 0.0, 1.0], (len(q), 1)))
    kinds.append(s[ra, rb])

    # Vertical faces. Pad with the skirt so that the outer border closes the surface.
    Hp = np.pad(H, 1, constant_values=base)
    Sp = np.pad(S, 1, mode="edge")
    for axis in (0, 1):
        if axis == 0:  # x-lines k (between samples k-1 and k) for k in [i0, i1), + I on the border
            lines = np.arange(i0, i1 + (1 if i1 == n_i else 0))
            lo_h = Hp[lines, j0 + 1 : j1 + 1]  # sample k-1 (padded index k)
            hi_h = Hp[lines + 1, j0 + 1 : j1 + 1]  # sample k
            lo_s = Sp[lines, j0 + 1 : j1 + 1]
            hi_s = Sp[lines + 1, j0 + 1 : j1 + 1]
        else:
            lines = np.arange(j0, j1 + (1 if j1 == n_j else 0))
            lo_h = Hp[i0 + 1 : i1 + 1, lines].T
            hi_h = Hp[i0 + 1 : i1 + 1, lines + 1].T
            lo_s = Sp[i0 + 1 : i1 + 1, lines].T
            hi_s = Sp[i0 + 1 : i1 + 1, lines + 1].T
        active = lo_h != hi_h
        kind = np.where(lo_h > hi_h, lo_s, hi_s)  # the face belongs to the higher sample
        key = np.stack([lo_h, hi_h] + ([kind.astype(float)] if by_surface else []), axis=-1)
        li, a, b = _runs(key, active)
        if len(li) == 0:
            continue
        k = lines[li]
        zl, zh = lo_h[li, a], hi_h[li, a]
        ztop, zbot = np.maximum(zl, zh), np.minimum(zl, zh)
        sign = np.where(zl > zh, 1.0, -1.0)  # normal towards the lower side
        t0 = (j0 if axis == 0 else i0) + a
        t1 = (j0 if axis == 0 else i0) + b
        line_c = (x0 if axis == 0 else y0) + k * res
        along0 = (y0 if axis == 0 else x0) + t0 * res
        along1 = (y0 if axis == 0 else x0) + t1 * res

        def pt(along, zz, line_c=line_c, axis=axis):
            return (
                np.stack([line_c, along, zz], -1)
                if axis == 0
                else np.stack([along, line_c, zz], -1)
            )

        q = np.stack([pt(along0, zbot), pt(along1, zbot), pt(along1, ztop), pt(along0, ztop)], 1)
        n = np.zeros((len(q), 3))
        n[:, axis] = sign
        corners.append(q)
        normals.append(n)
        kinds.append(kind[li, a])
    corners = np.concatenate(corners)
    normals = np.concatenate(normals)
    # Orient every quad counter-clockwise about its normal.
    c = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    flip = np.einsum("ij,ij->i", c, normals) < 0
    corners[flip] = corners[flip][:, ::-1]
    return corners, normals, np.concatenate(kinds).astype(np.uint8)


def tile_mesh(hf: Heightfield, i0, i1, j0, j1, *, by_surface=True, params=None, uv_offset=(0, 0)):
    """The TriMesh of samples [i0, i1) x [j0, j1). UVs: world metres / texture period, shifted by
    uv_offset so that the whole tile lies inside one texture image (no wrapping needed)."""
    params = params or MeshParams()
    corners, normals, kinds = _tile_quads(hf, i0, i1, j0, j1, by_surface)
    Q = len(corners)
    P = params.texture_period
    x_t = hf.origin[0] + i0 * hf.resolution
    y_t = hf.origin[1] + j0 * hf.resolution
    z_t = hf.heights.min() - SKIRT_DEPTH
    v = corners.reshape(-1, 3)
    n = np.repeat(normals, 4, axis=0)
    u_x, u_y, u_z = (v[:, 0] - x_t) / P, (v[:, 1] - y_t) / P, (v[:, 2] - z_t) / P
    # Tops map (x, y), faces on x-lines (y, z), faces on y-lines (x, z).
    uv = np.where(
        np.abs(n[:, 2:3]) > 0.5,
        np.stack([u_x, u_y], -1),
        np.where(np.abs(n[:, 0:1]) > 0.5, np.stack([u_y, u_z], -1), np.stack([u_x, u_z], -1)),
    )
    uv = np.clip(uv + np.asarray(uv_offset, dtype=float), 0.0, 1.0)
    base = 4 * np.arange(Q)[:, None]
    tri = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=0)
    mat = np.concatenate([kinds, kinds])
    order = np.argsort(mat, kind="stable")
    return TriMesh(v, n, uv, tri[order], mat[order])


def concatenate(meshes: list[TriMesh]) -> TriMesh:
    """One TriMesh of several, triangles grouped by material."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    tri = np.concatenate([m.triangles + o for m, o in zip(meshes, offsets, strict=True)])
    mat = np.concatenate([m.material for m in meshes])
    order = np.argsort(mat, kind="stable")
    return TriMesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.normals for m in meshes]),
        np.concatenate([m.uv for m in meshes]),
        tri[order],
        mat[order],
    )


# ----------------------------------------------------------------------------- files


def _fmt(arr: np.ndarray, line: str) -> str:
    if len(arr) == 0:
        return ""
    return "\n".join(line % tuple(r) for r in arr.tolist()) + "\n"


def write_obj(path: Path, mesh: TriMesh, mtl_name: str | None) -> None:
    """OBJ with vertex normals; with mtl_name also UVs and one `usemtl` group per surface kind.
    Positions, UVs and normals (axis directions) are each written once and indexed separately."""
    parts = [f"# hexdrake terrain, {len(mesh.triangles)} triangles\n"]
    if mtl_name:
        parts.append(f"mtllib {mtl_name}\n")

    def unique(a, decimals):
        u, inv = np.unique(np.round(a, decimals), axis=0, return_inverse=True)
        return u, inv.ravel()[mesh.triangles] + 1

    v, tv = unique(mesh.vertices, 6)
    n, tn = unique(mesh.normals, 6)
    parts.append(_fmt(v, "v %.6f %.6f %.6f"))
    parts.append(_fmt(n, "vn %g %g %g"))
    if mtl_name:
        uv, tt = unique(mesh.uv, 6)
        parts.append(_fmt(uv, "vt %.6f %.6f"))
    for kind in np.unique(mesh.material):
        sel = mesh.material == kind
        if mtl_name:
            parts.append(f"usemtl {Surface(kind).name.lower()}\n")
            idx = np.stack([tv[sel], tt[sel], tn[sel]], axis=2).reshape(-1, 9)
            parts.append(_fmt(idx, "f %d/%d/%d %d/%d/%d %d/%d/%d"))
        else:
            idx = np.stack([tv[sel], tn[sel]], axis=2).reshape(-1, 6)
            parts.append(_fmt(idx, "f %d//%d %d//%d %d//%d"))
    path.write_text("".join(parts))


def write_mtl(path: Path, kinds, suffix: str = "") -> None:
    lines = []
    for kind in kinds:
        name = Surface(kind).name.lower()
        lines += [
            f"newmtl {name}",
            "Ka 1.0 1.0 1.0",
            "Kd 1.0 1.0 1.0",
            "Ks 0.05 0.05 0.05",
            "Ns 10",
            "d 1.0",
            "illum 2",
            f"map_Kd {name}{suffix}.png",
            "",
        ]
    path.write_text("\n".join(lines))


def content_hash(hf: Heightfield, params: MeshParams) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(hf.heights).tobytes())
    h.update(np.ascontiguousarray(hf.surface).tobytes())
    h.update(np.asarray(hf.shape, dtype=np.int64).tobytes())
    meta = [hf.resolution, *hf.origin.tolist(), params.tile_size, params.texture_px]
    meta += [params.texture_period, MESH_VERSION]
    h.update(json.dumps(meta).encode())
    return h.hexdigest()[:20]


def default_cache_dir() -> Path:
    env = os.environ.get("HEXDRAKE_CACHE")
    return Path(env) / "terrain" if env else Path.home() / ".cache" / "hexdrake" / "terrain"


def tile_ranges(hf: Heightfield, tile_size: float):
    """[(i0, i1, j0, j1)] of the square tiles covering the heightfield."""
    n = max(1, int(round(tile_size / hf.resolution)))
    n_i, n_j = hf.shape
    return [
        (i, min(i + n, n_i), j, min(j + n, n_j)) for i in range(0, n_i, n) for j in range(0, n_j, n)
    ]


def export_terrain(
    hf: Heightfield, cache_dir: str | Path | None = None, params: MeshParams | None = None
) -> TerrainMeshFiles:
    """Writes (or reuses) the tile meshes and textures of `hf` under cache_dir/<content hash>/.
    Without params, the heightfield's own `mesh_params` (set by make_terrain) or the defaults."""
    from hexdrake.terrain.textures import read_png, texture_png, toned, write_png

    params = params or hf.mesh_params or MeshParams()
    n_tile = max(1, int(round(params.tile_size / hf.resolution)))
    if n_tile * hf.resolution > params.texture_period + 1e-9:
        raise ValueError(
            f"tile_size {params.tile_size} m exceeds texture_period {params.texture_period} m; "
            "a tile must fit inside one texture image"
        )
    root = Path(cache_dir) if cache_dir else default_cache_dir()
    folder = root / content_hash(hf, params)
    manifest = folder / "manifest.json"
    if manifest.is_file():
        m = json.loads(manifest.read_text())
        return TerrainMeshFiles(
            folder,
            [folder / f for f in m["visual"]],
            [folder / f for f in m["collision"]],
            [tuple(t) for t in m["tiles"]],
            m["triangles_visual"],
            m["triangles_collision"],
            [folder / f for f in m.get("illustration", [])],
        )
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=root))
    kinds = sorted(int(k) for k in np.unique(hf.surface))
    write_mtl(tmp / "terrain.mtl", kinds)
    write_mtl(tmp / "terrain_view.mtl", kinds, suffix="_view")
    for kind in kinds:
        name = Surface(kind).name.lower()
        src = texture_png(Surface(kind), params.texture_px, root / "textures")
        shutil.copyfile(src, tmp / f"{name}.png")
        if Surface(kind) in VIEW_TONE:
            write_png(tmp / f"{name}_view.png", toned(read_png(src), VIEW_TONE[Surface(kind)]))
        else:
            shutil.copyfile(src, tmp / f"{name}_view.png")
    tiles = tile_ranges(hf, params.tile_size)
    files = TerrainMeshFiles(folder, tiles=tiles)
    parts = []
    span = n_tile * hf.resolution / params.texture_period
    z_span = (hf.heights.max() - hf.heights.min() + SKIRT_DEPTH) / params.texture_period
    for i0, i1, j0, j1 in tiles:
        # A fixed pseudo-random texture offset per tile: neighbouring tiles show different parts
        # of the image, so the pattern does not repeat with the tile period.
        rng = np.random.default_rng([i0, j0, 7919])
        off = rng.uniform(0.0, [max(0.0, 1 - span), max(0.0, 1 - max(span, z_span))])
        name = f"tile_{i0:05d}_{j0:05d}"
        vis = tile_mesh(hf, i0, i1, j0, j1, by_surface=True, params=params, uv_offset=off)
        col = tile_mesh(hf, i0, i1, j0, j1, by_surface=False, params=params)
        parts.append(vis)
        write_obj(tmp / f"{name}_collision.obj", col, None)
        files.collision.append(folder / f"{name}_collision.obj")
        files.triangles_collision += len(col.triangles)
    # One render mesh for the whole terrain: viewers (Meshcat) then load each texture once.
    vis = concatenate(parts)
    write_obj(tmp / "terrain.obj", vis, "terrain.mtl")
    files.visual.append(folder / "terrain.obj")
    text = (tmp / "terrain.obj").read_text()  # the same mesh with the toned materials
    (tmp / "terrain_view.obj").write_text(
        text.replace("mtllib terrain.mtl\n", "mtllib terrain_view.mtl\n", 1)
    )
    files.illustration.append(folder / "terrain_view.obj")
    files.triangles_visual = len(vis.triangles)
    (tmp / "manifest.json").write_text(
        json.dumps(
            {
                "visual": [p.name for p in files.visual],
                "illustration": [p.name for p in files.illustration],
                "collision": [p.name for p in files.collision],
                "tiles": [list(map(int, t)) for t in tiles],
                "triangles_visual": files.triangles_visual,
                "triangles_collision": files.triangles_collision,
            }
        )
    )
    try:
        os.rename(tmp, folder)
    except OSError:  # another process finished the same terrain first: use theirs
        shutil.rmtree(tmp, ignore_errors=True)
        if not manifest.is_file():
            raise
    return files
