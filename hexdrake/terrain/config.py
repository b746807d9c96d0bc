"""The terrain section of a scenario: a generated terrain kind or a heightfield file."""

from dataclasses import dataclass, field


@dataclass
class TerrainConfig:
    # flat | blocks | corridor | chimney | yard | tunnel, or empty when `heightfield` is given
    kind: str = "flat"
    heightfield: str = ""  # .npy of heights [i, j] in m; relative to the scenario file's folder
    resolution: float = 0.025  # m per heightfield sample
    origin: list[float] = field(default_factory=lambda: [0.0, 0.0])  # world (x, y) of sample [0, 0]
    size: list[float] = field(default_factory=lambda: [6.0, 6.0])  # m, generated terrain extent
    seed: int = 0  # generator seed
