"""Map pictures in the thesis's Fig. 4 colouring (DESIGN.md conventions): classes, waypoints,
planned and travelled paths; PNG files through matplotlib.
"""

import numpy as np

from hexdrake.atomic import atomic_path
from hexdrake.mapping.layers import DenseLayers

CLASS_COLOURS = np.array(
    [
        (255, 255, 255),  # UNKNOWN: white
        (60, 180, 75),  # TRAVERSABLE: green
        (220, 30, 30),  # UNTRAVERSABLE: red
        (255, 150, 30),  # GROWN: orange
        (30, 60, 230),  # FRONTIER: blue
    ],
    dtype=np.uint8,
)
WAYPOINT_COLOUR = (135, 206, 250)  # light blue
PATH_COLOUR = (255, 105, 180)  # pink
TRAVELLED_COLOUR = (0, 0, 120)  # dark blue


def _as_xy(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] < 2:
        raise ValueError(f"{name} must be a (K, 2) array of world points, got shape {a.shape}")
    return a[:, :2]


def _paint(img_ij: np.ndarray, layers: DenseLayers, p_W: np.ndarray, colour) -> None:
    ij = layers.world_to_index(p_W)
    ok = layers.contains_index(ij)
    img_ij[ij[ok, 0], ij[ok, 1]] = colour


def _polyline(p_W: np.ndarray, step: float) -> np.ndarray:
    if len(p_W) < 2:
        return p_W
    seg = np.diff(p_W, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / step).astype(int))
    parts = [p_W[k] + seg[k] * (np.arange(n[k])[:, None] / n[k]) for k in range(len(seg))]
    return np.concatenate(parts + [p_W[-1:]], axis=0)


def to_image(
    layers: DenseLayers, waypoints=None, path=None, travelled=None, waypoint_radius: int = 1
) -> np.ndarray:
    """(J, I, 3) uint8 RGB image of the cell classes, x to the right and y up (row 0 is the
    largest y), with the travelled path (dark blue), planned path (pink) and waypoints (light
    blue discs of `waypoint_radius` cells) drawn over it."""
    cls = np.asarray(layers.cell_class)
    img = CLASS_COLOURS[np.minimum(cls, len(CLASS_COLOURS) - 1)]  # (I, J, 3), [i, j]
    step = 0.5 * layers.resolution
    if travelled is not None:
        _paint(img, layers, _polyline(_as_xy(travelled, "travelled"), step), TRAVELLED_COLOUR)
    if path is not None:
        _paint(img, layers, _polyline(_as_xy(path, "path"), step), PATH_COLOUR)
    if waypoints is not None:
        w = _as_xy(waypoints, "waypoints")
        r = int(waypoint_radius)
        off = np.array([(a, b) for a in range(-r, r + 1) for b in range(-r, r + 1)])
        off = off[(off**2).sum(axis=1) <= r * r] * layers.resolution
        _paint(img, layers, (w[:, None, :] + off[None]).reshape(-1, 2), WAYPOINT_COLOUR)
    return np.ascontiguousarray(img.transpose(1, 0, 2)[::-1])


def write_png(filename, layers: DenseLayers, scale: int = 1, **overlays) -> None:
    """Write to_image(layers, **overlays) to a PNG file (atomically), each cell `scale` x `scale`
    pixels."""
    from matplotlib import image as mpimage

    img = to_image(layers, **overlays)
    if scale > 1:
        img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
    with atomic_path(filename) as tmp:
        mpimage.imsave(tmp, img, format="png")
