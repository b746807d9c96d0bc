"""2.5D elevation mapping (thesis 4.3): quadtree map, cache window, traversability, cost,
frontiers and clustering. Pure numpy/scipy/numba; imports no pydrake."""

from hexdrake.mapping.elevation_map import ElevationMap
from hexdrake.mapping.image import to_image, write_png
from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.mapping.mapfile import MapFileError
from hexdrake.mapping.params import MapParams

__all__ = [
    "CellClass",
    "DenseLayers",
    "ElevationMap",
    "MapFileError",
    "MapParams",
    "MapSnapshot",
    "to_image",
    "write_png",
]
