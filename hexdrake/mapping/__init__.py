"""2.5D elevation mapping (thesis 4.3): quadtree map, cache window, traversability, cost,
frontiers and clustering. Pure numpy/scipy; imports no pydrake."""

from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.mapping.params import MapParams

__all__ = ["CellClass", "DenseLayers", "MapParams", "MapSnapshot"]
