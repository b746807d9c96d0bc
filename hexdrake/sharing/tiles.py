"""Quantised map tiles, the payload of a map update (hexdrake_lcm.map_update_t): heights as
int16 steps above a per-tile base, one cell byte (class and visited bit) and a uint8 log-scale
variance per cell, all tiles' layers zlib-compressed together."""

import math
import zlib
from dataclasses import dataclass

import numpy as np

from hexdrake.messages.codec import MessageError

UNKNOWN_HEIGHT = -32768  # int16 height of an unknown cell
VAR_UNKNOWN = 255  # uint8 variance of an unknown cell
VAR_STEPS_PER_OCTAVE = 8
VAR_MIN_LOG2 = -30.0  # q = 0 is 2^-30 m^2 (sigma 31 um); q = 254 is 2^1.75 m^2
VISITED_BIT = 0x80
CLASS_MASK = 0x07
MAX_CLASS = 4  # CellClass.FRONTIER


@dataclass
class QuantizedTiles:
    """K quantised tiles of T x T cells: tile coordinates, absolute heights in steps (int64,
    UNKNOWN_HEIGHT-free: unknown cells are masked by var == VAR_UNKNOWN), cell bytes and
    variance codes."""

    coords: np.ndarray  # (K, 2) int64 tile coordinates (ti, tj)
    height: np.ndarray  # (K, T, T) int64 absolute height steps (0 where unknown)
    cell: np.ndarray  # (K, T, T) uint8: class | visited << 7
    var: np.ndarray  # (K, T, T) uint8 variance code, VAR_UNKNOWN where unknown

    def __len__(self) -> int:
        return len(self.coords)

    def take(self, idx) -> "QuantizedTiles":
        return QuantizedTiles(self.coords[idx], self.height[idx], self.cell[idx], self.var[idx])


def quantize(coords, elevation, variance, cell_class, visited, height_step: float):
    """QuantizedTiles of map tiles (ElevationMap.read_tiles' arrays)."""
    elev = np.asarray(elevation, dtype=np.float64)
    var = np.asarray(variance, dtype=np.float64)
    known = np.isfinite(elev) & np.isfinite(var)
    h = np.zeros(elev.shape, dtype=np.int64)
    h[known] = np.round(elev[known] / height_step).astype(np.int64)
    v = np.full(var.shape, VAR_UNKNOWN, dtype=np.uint8)
    with np.errstate(divide="ignore"):
        code = np.round(
            (np.log2(np.maximum(var[known], 1e-300)) - VAR_MIN_LOG2) * VAR_STEPS_PER_OCTAVE
        )
    v[known] = np.clip(code, 0, 254).astype(np.uint8)
    cell = (np.asarray(cell_class, dtype=np.uint8) & CLASS_MASK) | np.where(
        np.asarray(visited) > 0, VISITED_BIT, 0
    ).astype(np.uint8)
    return QuantizedTiles(np.asarray(coords, dtype=np.int64).reshape(-1, 2), h, cell, v)


def dequantize(q: QuantizedTiles, height_step: float):
    """(elevation, variance float32 (K, T, T), cell_class, visited uint8) of quantised tiles."""
    known = q.var != VAR_UNKNOWN
    elev = np.full(q.height.shape, np.nan, dtype=np.float32)
    elev[known] = (q.height[known] * height_step).astype(np.float32)
    var = np.full(q.height.shape, np.inf, dtype=np.float32)
    code = q.var[known].astype(np.float64)
    var[known] = np.exp2(code / VAR_STEPS_PER_OCTAVE + VAR_MIN_LOG2).astype(np.float32)
    return elev, var, q.cell & CLASS_MASK, (q.cell >> 7).astype(np.uint8)


def changed_tiles(new: QuantizedTiles, old: QuantizedTiles, variance_tolerance: int):
    """(K,) bool: tiles of `new` differing from the same tiles `old` (same order) in a height
    step, a cell byte, knownness, or a variance by variance_tolerance codes or more."""
    if len(new) == 0:
        return np.zeros(0, dtype=bool)
    kn, ko = new.var != VAR_UNKNOWN, old.var != VAR_UNKNOWN
    diff = (kn != ko) | (new.cell != old.cell) | (kn & (new.height != old.height))
    dv = np.abs(new.var.astype(np.int16) - old.var.astype(np.int16))
    diff |= kn & ko & (dv >= variance_tolerance)
    return diff.reshape(len(new), -1).any(axis=1)


def pack(q: QuantizedTiles) -> tuple[np.ndarray, bytes]:
    """(bases (K,) int64 height steps, zlib payload) of quantised tiles: per tile T*T int16
    little-endian heights above its base (UNKNOWN_HEIGHT: unknown), T*T cell bytes, T*T
    variance codes."""
    K = len(q)
    if K == 0:
        return np.zeros(0, np.int64), b""
    known = q.var != VAR_UNKNOWN
    big = np.iinfo(np.int64).max
    base = np.where(known, q.height, big).reshape(K, -1).min(axis=1)
    base[base == big] = 0
    rel = q.height - base[:, None, None]
    rel = np.where(known, np.clip(rel, -32767, 32767), UNKNOWN_HEIGHT).astype("<i2")
    raw = b"".join(rel[k].tobytes() + q.cell[k].tobytes() + q.var[k].tobytes() for k in range(K))
    return base, zlib.compress(raw, 6)


def unpack(coords, bases, data: bytes, T: int) -> QuantizedTiles:
    """QuantizedTiles from a map update's arrays; MessageError when the payload does not hold
    exactly len(coords) tiles of T x T cells or holds impossible values."""
    coords = np.asarray(coords, dtype=np.int64).reshape(-1, 2)
    K = len(coords)
    per = T * T * 4
    want = K * per
    if K == 0:
        if data:
            raise MessageError("map: data for no tile")
        return QuantizedTiles(
            coords, *(np.zeros((0, T, T), d) for d in (np.int64, np.uint8, np.uint8))
        )
    try:
        d = zlib.decompressobj()
        raw = d.decompress(bytes(data), want + 1)  # never inflate past what K tiles need
    except zlib.error as e:
        raise MessageError(f"map: tile data is not zlib ({e})") from None
    if len(raw) != want or not d.eof:
        raise MessageError(f"map: tile data holds {len(raw)}{'' if d.eof else '+'} bytes, "
                           f"{K} tiles of {T} x {T} need {want}")  # fmt: skip
    a = np.frombuffer(raw, dtype=np.uint8).reshape(K, per)
    rel = a[:, : 2 * T * T].copy().view("<i2").reshape(K, T, T).astype(np.int64)
    cell = a[:, 2 * T * T : 3 * T * T].reshape(K, T, T).copy()
    var = a[:, 3 * T * T :].reshape(K, T, T).copy()
    unknown_h = rel == UNKNOWN_HEIGHT
    if np.any(unknown_h != (var == VAR_UNKNOWN)):
        raise MessageError("map: tile data: unknown heights and unknown variances disagree")
    if np.any((cell & CLASS_MASK) > MAX_CLASS) or np.any(cell & 0x78):
        raise MessageError("map: tile data: a cell byte outside CellClass")
    b = np.asarray(bases, dtype=np.int64).reshape(-1)
    if len(b) != K:
        raise MessageError(f"map: {len(b)} tile bases for {K} tiles")
    height = np.where(unknown_h, 0, rel + b[:, None, None])
    return QuantizedTiles(coords, height, cell, var)


def window_tiles(p_W, resolution: float, tile_cells: int, window_m: float):
    """(ti0, tj0, ni, nj): the square of whole tiles, at least window_m wide, centred on the
    tile of p_W (x, y)."""
    tile_m = tile_cells * resolution
    n = max(1, math.ceil(window_m / tile_m - 1e-9))
    ct = np.floor(np.asarray(p_W, dtype=float)[:2] / tile_m).astype(np.int64)
    return int(ct[0] - n // 2), int(ct[1] - n // 2), n, n
