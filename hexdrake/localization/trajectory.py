"""Trajectories as time-stamped poses, and TUM files (``t x y z qx qy qz qw``; thesis 3.1, eq. 1).

A malformed file raises :class:`TrajectoryFormatError` naming the file and line, so that a command
can print it without a traceback.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexdrake.atomic import write_text
from hexdrake.localization.quaternion import normalize, to_rotation_matrix

# Largest |coordinate| of a position: 1e8 m (100 000 km) holds any local or Earth-centred frame;
# past it the metrics' squares and alignments lose every digit (1e308 overflows to inf).
MAX_POSITION_M = 1.0e8


class TrajectoryFormatError(ValueError):
    """A TUM file that cannot be read: the message is ``file:line: problem (expected form)``."""


@dataclass
class Trajectory:
    """Poses X_WB at times t: positions p (N, 3) [m], unit quaternions q (N, 4) [qx qy qz qw]."""

    t: np.ndarray  # (N,) s, strictly increasing
    p: np.ndarray  # (N, 3) m
    q: np.ndarray  # (N, 4) scalar last

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        self.p = np.asarray(self.p, dtype=float).reshape(-1, 3)
        self.q = np.asarray(self.q, dtype=float).reshape(-1, 4)
        n = len(self.t)
        if self.p.shape[0] != n or self.q.shape[0] != n:
            raise ValueError(
                f"Trajectory needs as many positions and quaternions as times: t {n}, "
                f"p {self.p.shape[0]}, q {self.q.shape[0]}"
            )
        if n and not (np.all(np.isfinite(self.t)) and np.all(np.isfinite(self.p))):
            raise ValueError("Trajectory times and positions must be finite")
        if n > 1 and np.any(np.diff(self.t) <= 0):
            raise ValueError("Trajectory times must be strictly increasing")
        if n:
            self.q = normalize(self.q)

    def __len__(self) -> int:
        return len(self.t)

    def matrices(self) -> np.ndarray:
        """Homogeneous 4x4 poses (N, 4, 4)."""
        T = np.zeros((len(self), 4, 4))
        T[:, :3, :3] = to_rotation_matrix(self.q)
        T[:, :3, 3] = self.p
        T[:, 3, 3] = 1.0
        return T

    def select(self, idx) -> "Trajectory":
        return Trajectory(self.t[idx], self.p[idx], self.q[idx])

    @staticmethod
    def empty() -> "Trajectory":
        return Trajectory(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))


def parse_tum(text: str, source: str = "<string>") -> Trajectory:
    """Parses TUM text; '#' starts a comment, blank lines are skipped."""
    rows, lines = [], []
    for k, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.replace(",", " ").split()
        if len(fields) != 8:
            raise TrajectoryFormatError(
                f"{source}:{k}: expected 8 numbers 't x y z qx qy qz qw', got {len(fields)}"
            )
        try:
            vals = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise TrajectoryFormatError(
                f"{source}:{k}: '{bad}' is not a number (expected 't x y z qx qy qz qw')"
            ) from None
        if not all(np.isfinite(vals)):
            raise TrajectoryFormatError(f"{source}:{k}: NaN or infinite value")
        if max(abs(v) for v in vals[1:4]) > MAX_POSITION_M:
            raise TrajectoryFormatError(
                f"{source}:{k}: position {vals[1]:g} {vals[2]:g} {vals[3]:g} m is beyond the "
                f"+-{MAX_POSITION_M:g} m a trajectory may hold (positions are in metres)"
            )
        if np.linalg.norm(vals[4:]) < 1e-6:
            raise TrajectoryFormatError(f"{source}:{k}: quaternion qx qy qz qw has zero norm")
        if rows and vals[0] <= rows[-1][0]:
            raise TrajectoryFormatError(
                f"{source}:{k}: timestamp {vals[0]} is not after the previous one "
                f"({rows[-1][0]} on line {lines[-1]}); timestamps must increase"
            )
        rows.append(vals)
        lines.append(k)
    if not rows:
        return Trajectory.empty()
    a = np.array(rows)
    return Trajectory(a[:, 0], a[:, 1:4], a[:, 4:8])


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def read_tum(path: str | Path) -> Trajectory:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise TrajectoryFormatError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise TrajectoryFormatError(f"{path}: not a text file") from None
    return parse_tum(text, str(path))


def format_tum(traj: Trajectory) -> str:
    a = np.column_stack([traj.t, traj.p, traj.q])
    return "".join(
        f"{r[0]:.6f} {r[1]:.6f} {r[2]:.6f} {r[3]:.6f} {r[4]:.7f} {r[5]:.7f} {r[6]:.7f} {r[7]:.7f}\n"
        for r in a
    )


def write_tum(path: str | Path, traj: Trajectory) -> None:
    write_text(path, "# t x y z qx qy qz qw\n" + format_tum(traj))  # atomically
