"""Dense map layers and cell classes: the exchange format between mapping, planning and the
systems (thesis 4.3; colours and values are part of the file format, DESIGN.md "Conventions")."""

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class CellClass(IntEnum):
    UNKNOWN = 0  # white
    TRAVERSABLE = 1  # green
    UNTRAVERSABLE = 2  # red
    GROWN = 3  # orange: grown untraversable (4.3.2)
    FRONTIER = 4  # blue (4.3.4)


@dataclass
class DenseLayers:
    """Dense arrays over a rectangle of the map lattice, indexed [i, j]; cell centre
    origin + (i + 0.5, j + 0.5) * resolution. Unknown cells: elevation NaN, variance inf."""

    elevation: np.ndarray  # (I, J) float, m; NaN where unknown
    variance: np.ndarray  # (I, J) float, m^2; inf where unknown
    cell_class: np.ndarray  # (I, J) uint8, CellClass values
    cost: np.ndarray  # (I, J) float, distance cost (Algorithm 1 / ERRATA 4)
    origin: np.ndarray  # (2,) world (x, y) of the corner of cell [0, 0], m
    resolution: float  # m

    def __post_init__(self):
        self.origin = np.asarray(self.origin, dtype=float).reshape(2)
        shape = np.shape(self.cell_class)
        for name in ("elevation", "variance", "cost"):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(
                    f"DenseLayers.{name} has shape {np.shape(getattr(self, name))}, "
                    f"expected {shape} like cell_class"
                )
        if not self.resolution > 0:
            raise ValueError(f"DenseLayers.resolution must be positive, got {self.resolution}")

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(np.shape(self.cell_class))

    def world_to_index(self, p_W) -> np.ndarray:
        """(..., 2) world points -> (..., 2) integer cell indices (may be out of bounds)."""
        p = np.asarray(p_W, dtype=float)[..., :2]
        return np.floor((p - self.origin) / self.resolution).astype(np.int64)

    def index_to_world(self, ij) -> np.ndarray:
        """(..., 2) integer indices -> (..., 2) world cell centres."""
        return self.origin + (np.asarray(ij, dtype=float) + 0.5) * self.resolution

    def contains_index(self, ij) -> np.ndarray:
        ij = np.asarray(ij)
        return (
            (ij[..., 0] >= 0)
            & (ij[..., 0] < self.shape[0])
            & (ij[..., 1] >= 0)
            & (ij[..., 1] < self.shape[1])
        )


@dataclass(frozen=True)
class MapSnapshot:
    """An immutable snapshot of the cache window passed between systems (DESIGN.md data flow)."""

    layers: DenseLayers
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (K, 2) world m
    time: float = 0.0  # s, simulated time of the map update

    def __post_init__(self):
        L = self.layers
        for a in (L.elevation, L.variance, L.cell_class, L.cost, L.origin, self.waypoints):
            if isinstance(a, np.ndarray):
                a.flags.writeable = False

    def __deepcopy__(self, memo):
        """Itself: its arrays are read-only (pydrake deep-copies abstract state and port values
        at every update; a 130 m window's layers are 13 MB)."""
        memo[id(self)] = self
        return self


def empty_snapshot() -> MapSnapshot:
    """The model value of a `map` port: a snapshot with no cells (a map not yet arrived)."""
    z = np.zeros((0, 0))
    return MapSnapshot(
        DenseLayers(z, z, np.zeros((0, 0), np.uint8), z, np.zeros(2), 1.0), time=-1.0
    )
