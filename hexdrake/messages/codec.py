"""Channels and checked decoding of the sharing messages: a message that is truncated, of another
type, out of its ranges or not finite where a number must be is refused with a MessageError
naming the reason, so neither the robot nor a station acts on it (issue 13)."""

import math
import re
import struct

from hexdrake.messages.hexdrake_lcm import (
    ack_t,
    command_t,
    map_update_t,
    path_t,
    pose_t,
    status_t,
)

# channel suffix -> LCM type: the channels are "<robot>/<suffix>"
CHANNELS = {
    "map": map_update_t,
    "pose": pose_t,
    "path": path_t,
    "status": status_t,
    "command": command_t,
    "ack": ack_t,
}
COMMAND_KINDS = {
    command_t.GOAL: "goal",
    command_t.PAUSE: "pause",
    command_t.RESUME: "resume",
    command_t.SAVE_MAP: "save_map",
    command_t.CLEAR_MAP: "clear_map",
    command_t.RETURN_TO_START: "return_to_start",
    command_t.RESEND: "resend",
    command_t.REFRESH: "refresh",
}
MAX_MESSAGE_BYTES = 4 << 20  # larger payloads are refused before decoding
MAX_TILES = 4096  # tiles in one map update (an 18 m window at 7.5 cm holds 900)
# tiles in the window a map update describes (a team shares the whole world: 512 x 512 at most)
MAX_WINDOW_TILES = 1 << 18
MAX_TILE_CELLS = 64
MAX_POINTS = 100_000  # path points, waypoints
MAX_SEQS = 4096  # seqs of one RESEND
MAX_TEXT = 1024  # characters of a string field
_ROBOT_NAME = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


class MessageError(ValueError):
    """A message refused: malformed, truncated, unknown channel or out-of-range values."""


def valid_robot_name(name: str) -> str:
    """The robot's name as channels use it (letters, digits, _ and -); ValueError otherwise."""
    if not isinstance(name, str) or not _ROBOT_NAME.match(name):
        raise ValueError(
            f"robot name must be 1-64 letters, digits, '_' or '-' (it prefixes the LCM "
            f"channels), got {name!r}"
        )
    return name


def channel(robot: str, suffix: str) -> str:
    if suffix not in CHANNELS:
        raise ValueError(f"unknown channel suffix {suffix!r}; known: {', '.join(CHANNELS)}")
    return f"{robot}/{suffix}"


def split_channel(name: str, robot: str | None = None) -> str:
    """The suffix of a channel "<robot>/<suffix>" (map, pose, ...); MessageError for a channel
    of another robot or an unknown suffix."""
    robot_part, _, suffix = str(name).rpartition("/")
    if suffix not in CHANNELS or not robot_part:
        raise MessageError(f"unknown channel {name!r}")
    if robot is not None and robot_part != robot:
        raise MessageError(f"channel {name!r} is not robot {robot!r}'s")
    return suffix


def decode(suffix: str, data: bytes):
    """The message of channel suffix `suffix` decoded from `data` and checked (MessageError)."""
    if suffix not in CHANNELS:
        raise MessageError(f"unknown channel suffix {suffix!r}")
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError(f"{suffix}: payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise MessageError(f"{suffix}: {len(data)} bytes, more than {MAX_MESSAGE_BYTES}")
    lcm_type = CHANNELS[suffix]
    try:
        msg = lcm_type.decode(bytes(data))
    except ValueError as e:  # lcm-gen's "Decode error": another type's fingerprint
        raise MessageError(f"{suffix}: not a {lcm_type.__name__} ({e})") from None
    except (struct.error, MemoryError, OverflowError, UnicodeError) as e:
        raise MessageError(f"{suffix}: truncated or malformed {lcm_type.__name__} ({e})") from None
    _CHECKS[suffix](msg)
    return msg


def _finite(name: str, *values) -> None:
    for v in values:
        if not math.isfinite(v):
            raise MessageError(f"{name} must be finite, got {v}")


def _count(name: str, n: int, limit: int) -> None:
    if not 0 <= n <= limit:
        raise MessageError(f"{name} must be in [0, {limit}], got {n}")


def _text(name: str, s: str) -> None:
    if len(s) > MAX_TEXT:
        raise MessageError(f"{name} is longer than {MAX_TEXT} characters")


def _check_map(m: map_update_t) -> None:
    if m.seq < 0:
        raise MessageError(f"map: seq must be >= 0, got {m.seq}")
    if m.epoch < 0:
        raise MessageError(f"map: epoch must be >= 0, got {m.epoch}")
    _finite("map: resolution", m.resolution)
    _finite("map: height_step", m.height_step)
    _finite("map: map_time", m.map_time)
    if not m.resolution > 0 or not m.height_step > 0:
        raise MessageError(f"map: resolution and height_step must be > 0, got {m.resolution}, "
                           f"{m.height_step}")  # fmt: skip
    if not 1 <= m.tile_cells <= MAX_TILE_CELLS:
        raise MessageError(f"map: tile_cells must be in [1, {MAX_TILE_CELLS}], got {m.tile_cells}")
    _count("map: n_tiles", m.n_tiles, MAX_TILES)
    ti0, tj0, ni, nj = m.window
    if ni < 0 or nj < 0 or ni * nj > MAX_WINDOW_TILES:
        raise MessageError(f"map: window {list(m.window)} is not a window of at most "
                           f"{MAX_WINDOW_TILES} tiles")  # fmt: skip
    for i, j in zip(m.tile_i, m.tile_j, strict=True):
        if not (ti0 <= i < ti0 + ni and tj0 <= j < tj0 + nj):
            raise MessageError(f"map: tile ({i}, {j}) lies outside the window {list(m.window)}")
    _count("map: n_waypoints", m.n_waypoints, MAX_POINTS)
    for w in m.waypoints:
        _finite("map: waypoints", *w)
    _count("map: data_size", m.data_size, MAX_MESSAGE_BYTES)


def _check_pose(m: pose_t) -> None:
    _finite("pose: position", *m.position)
    _finite("pose: quaternion", *m.quaternion)
    n = math.sqrt(sum(q * q for q in m.quaternion))
    if abs(n - 1.0) > 1e-3:
        raise MessageError(f"pose: quaternion must have unit norm, got {n:.6g}")


def _check_path(m: path_t) -> None:
    _count("path: n_points", m.n_points, MAX_POINTS)
    for p in m.points:
        _finite("path: points", *p)
    if any(math.isinf(g) for g in m.goal):
        raise MessageError(f"path: goal must be finite or NaN, got {list(m.goal)}")


def _check_status(m: status_t) -> None:
    for name in ("mode", "event", "operator_result"):
        _text(f"status: {name}", getattr(m, name))
    _finite("status: explored_area_m2", m.explored_area_m2)
    if any(math.isinf(g) for g in m.goal):
        raise MessageError(f"status: goal must be finite or NaN, got {list(m.goal)}")


def _check_command(m: command_t) -> None:
    if m.kind not in COMMAND_KINDS:
        raise MessageError(f"command: unknown kind {m.kind}")
    _text("command: station", m.station)
    if m.kind == command_t.GOAL:
        _finite("command: goal", *m.goal)
        if max(abs(m.goal[0]), abs(m.goal[1])) > 1e7:
            raise MessageError(f"command: goal {list(m.goal)} is beyond +-1e7 m")
    _count("command: n_seqs", m.n_seqs, MAX_SEQS)


def _check_ack(m: ack_t) -> None:
    _text("ack: station", m.station)
    _text("ack: detail", m.detail)


_CHECKS = {
    "map": _check_map,
    "pose": _check_pose,
    "path": _check_path,
    "status": _check_status,
    "command": _check_command,
    "ack": _check_ack,
}
