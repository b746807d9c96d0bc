"""The mapping stage's inputs, recorded from a run and replayed offline (pure, no pydrake).

A live exploration is closed-loop: change the SLAM back end and the explorer walks another path,
so two live runs compare two paths as much as two back ends (one run's map RMSE swings by a
factor of two with the path). Recording what the mapping stage received (each update's time,
the source's pose and the camera-frame cloud, the explorer's clear requests) and feeding it
through MappingPipeline again compares back-end settings on the very same inputs, in minutes
rather than a live run each (`hexdrake explore --record-mapper-inputs`,
`hexdrake bench slam --replay RUN_DIR`).

The recording is a folder: `meta.json` (format, version, the camera's mount X_BC, the run's
source) and numbered chunks `chunk_NNNNNN.npz` of `chunk_updates` updates each, every file
written atomically, so memory stays bounded however long the run and a run interrupted keeps
every chunk it finished (the open chunk is written at close). A chunk holds plain arrays only
(loaded with allow_pickle=False): `t` (K,), `X` (K, 4, 4), `n` (K,) points per update, `points`
(sum n, 3) float64 (the pipeline's own dtype, so a replay reproduces the run exactly), `clear`
(K, 3) with NaN where an update had no clear request, `reset` (K,) bool: the operator cleared
the map just before that update. About 0.5-0.6 MB per update of a D435's strided cloud (2.5-3
MB per simulated second at 5 Hz). A write that fails (a full disk) stops the recording with a
warning, never the run.
"""

from __future__ import annotations

import json
import re
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from hexdrake.atomic import atomic_path, write_bytes

FORMAT = "hexdrake-mapper-inputs"
VERSION = 1
_CHUNK = re.compile(r"chunk_(\d{6})\.npz")
_ARRAYS = ("t", "X", "n", "points", "clear", "reset")  # what every chunk holds


class RecordingError(ValueError):
    """A recording that cannot be read: missing, another format or version, bad arrays."""


class InputRecorder:
    """Writes the mapping stage's inputs into `folder` (created; refused if it already holds a
    recording). add() per update; close() writes the open chunk (also on exceptions: call it
    from a finally)."""

    def __init__(self, folder, X_BC, *, meta: dict | None = None, chunk_updates: int = 100):
        if chunk_updates < 1:
            raise ValueError(f"chunk_updates must be >= 1, got {chunk_updates}")
        self.folder = Path(folder)
        if (self.folder / "meta.json").exists() or (
            self.folder.is_dir() and any(_CHUNK.fullmatch(p.name) for p in self.folder.iterdir())
        ):
            raise RecordingError(f"{self.folder} already holds a recording (meta.json or chunks)")
        self.folder.mkdir(parents=True, exist_ok=True)
        X = np.asarray(X_BC, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise ValueError("X_BC must be a finite 4x4 transform")
        info = {"format": FORMAT, "version": VERSION, "X_BC": X.tolist()}
        info.update(meta or {})
        write_bytes(self.folder / "meta.json", (json.dumps(info, indent=1) + "\n").encode())
        self.chunk_updates = int(chunk_updates)
        self.updates = 0
        self.chunks = 0
        self._buf: list[tuple] = []
        self.closed = False
        self.failed: str | None = None  # why the recording stopped early (a write failed)
        self._reset = False

    def mark_reset(self) -> None:
        """The operator cleared the map: the next update recorded carries the flag."""
        self._reset = True

    def add(self, t: float, X_WB, points_C, clear=None) -> None:
        if self.closed:
            raise RecordingError("the recorder is closed")
        if self.failed is not None:
            return
        c = np.full(3, np.nan)
        if clear is not None and np.asarray(clear).size == 3:
            c = np.asarray(clear, dtype=float).reshape(3)
        self._buf.append((
            float(t),
            np.array(X_WB, dtype=float).reshape(4, 4),
            np.array(points_C, dtype=np.float64).reshape(-1, 3),
            c,
            self._reset,
        ))  # fmt: skip
        self._reset = False
        self.updates += 1
        if len(self._buf) >= self.chunk_updates:
            self._flush()

    def _flush(self) -> None:
        if not self._buf or self.failed is not None:
            return
        t, X, pts, clear, reset = zip(*self._buf, strict=True)
        path = self.folder / f"chunk_{self.chunks:06d}.npz"
        self._buf = []
        try:
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.savez(
                        f, t=np.array(t), X=np.stack(X), n=np.array([len(p) for p in pts]),
                        points=np.concatenate(pts) if pts else np.zeros((0, 3)),
                        clear=np.stack(clear), reset=np.array(reset, dtype=bool),
                    )  # fmt: skip
        except OSError as e:
            self.failed = f"{path}: {e}"
            print(f"warning: the mapper-input recording stopped: {self.failed} (the "
                  f"{self.chunks} chunks before are kept)", file=sys.stderr)  # fmt: skip
            return
        self.chunks += 1

    def close(self) -> None:
        if not self.closed:
            self._flush()
            self.closed = True


def read_meta(folder) -> dict:
    """The recording's meta.json, checked (a clear RecordingError when it is not one)."""
    folder = Path(folder)
    path = folder / "meta.json"
    if not path.is_file():
        raise RecordingError(f"{folder} holds no mapper-input recording (no meta.json)")
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise RecordingError(f"{path}: not readable JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise RecordingError(f"{path}: not a {FORMAT} recording")
    if meta.get("version") != VERSION:
        raise RecordingError(
            f"{path}: version {meta.get('version')!r}, this hexdrake reads version {VERSION}"
        )
    X = np.asarray(meta.get("X_BC"), dtype=float)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        raise RecordingError(f"{path}: X_BC is not a finite 4x4 transform")
    return meta


def chunk_paths(folder) -> list[Path]:
    """The chunks in order; a gap in their numbers is an error (a chunk lost)."""
    folder = Path(folder)
    found = sorted((int(m.group(1)), p) for p in folder.iterdir()
                   if (m := _CHUNK.fullmatch(p.name)))  # fmt: skip
    for k, (i, p) in enumerate(found):
        if i != k:
            raise RecordingError(f"{folder}: chunk {k:06d} is missing (next is {p.name})")
    return [p for _, p in found]


def _chunk(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in _ARRAYS}
    except KeyError as e:
        raise RecordingError(f"{path}: array {e} missing") from None
    except ValueError as e:  # object arrays need pickle: refused
        raise RecordingError(f"{path}: {e}") from None
    except (OSError, EOFError, zipfile.BadZipFile) as e:
        raise RecordingError(f"{path}: truncated or not an npz file ({e})") from None
    K = len(d["t"])
    n = d["n"]
    if (
        d["t"].shape != (K,) or d["X"].shape != (K, 4, 4) or n.shape != (K,)
        or d["clear"].shape != (K, 3) or d["reset"].shape != (K,)
        or d["points"].ndim != 2 or d["points"].shape[1] != 3
        or not np.issubdtype(n.dtype, np.integer) or (n < 0).any()
        or int(n.sum()) != len(d["points"])
    ):  # fmt: skip
        raise RecordingError(f"{path}: inconsistent array shapes")
    return d


def check_chunks(folder) -> list[Path]:
    """The chunks, each opened (its zip directory read, no array loaded): a truncated chunk is
    found before a replay starts, not after minutes of it."""
    paths = chunk_paths(folder)
    for path in paths:
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = set(_ARRAYS) - set(z.files)
        except (OSError, EOFError, ValueError, zipfile.BadZipFile) as e:
            raise RecordingError(f"{path}: truncated or not an npz file ({e})") from None
        if missing:
            raise RecordingError(f"{path}: array {sorted(missing)[0]!r} missing")
    return paths


def read_inputs(folder, *, with_reset: bool = False) -> Iterator[tuple]:
    """(t, X_WB 4x4, points_C (N, 3), clear [x, y, r] or None) per recorded update, in order, a
    chunk in memory at a time; with_reset: and whether the map was cleared just before it."""
    read_meta(folder)
    for path in check_chunks(folder):
        d = _chunk(path)
        off = np.r_[0, np.cumsum(d["n"])]
        for k in range(len(d["t"])):
            c = d["clear"][k]
            item = (float(d["t"][k]), d["X"][k], d["points"][off[k]:off[k + 1]],
                    None if np.isnan(c).any() else c.copy())  # fmt: skip
            yield (*item, bool(d["reset"][k])) if with_reset else item
