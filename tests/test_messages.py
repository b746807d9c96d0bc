"""The LCM messages: the committed Python is lcm-gen's output of the .lcm files (regenerated and
compared, fingerprints included), messages round-trip, and malformed, truncated, foreign,
unknown-channel and NaN messages are refused with a reason."""

import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hexdrake.messages import (
    MessageError,
    ack_t,
    command_t,
    decode,
    map_update_t,
    path_t,
    pose_t,
    split_channel,
    status_t,
    valid_robot_name,
)

MESSAGES = Path(__file__).resolve().parent.parent / "hexdrake" / "messages"
LCM_GEN = shutil.which("lcm-gen") or str(Path(sys.executable).parent / "lcm-gen")


def _fingerprint_of_lcm(text: str) -> int:
    """LCM's type hash, computed here from the .lcm text as the LCM spec defines it (member
    names, primitive type names and array dimensions; 0x12345678 seed, signed 64-bit), then
    rotated as lcm-gen's _get_hash_recursive does for a type without nested types."""
    import re

    body = text[text.index("{") + 1 : text.rindex("}")]
    body = re.sub(r"//[^\n]*", "", body)
    v = 0x12345678

    def add_byte(v, b):  # lcm-gen's hash_update on a signed int64_t (>> sign-extends)
        signed = v - (1 << 64) if v >= 1 << 63 else v
        return (((signed << 8) ^ (signed >> 55)) + b) & 0xFFFFFFFFFFFFFFFF

    def add_str(v, s):
        v = add_byte(v, len(s))
        for c in s.encode():
            v = add_byte(v, c)
        return v

    for stmt in body.split(";"):
        stmt = stmt.strip()
        if not stmt or stmt.startswith("const"):
            continue
        m = re.match(r"(\w+)\s+(\w+)((?:\s*\[[^\]]+\])*)$", stmt)
        assert m, stmt
        typ, name, dims = m.group(1), m.group(2), re.findall(r"\[\s*([^\]\s]+)\s*\]", m.group(3))
        v = add_str(v, name)
        v = add_str(v, typ)  # every member is a primitive type here
        v = add_byte(v, len(dims))
        for d in dims:
            v = add_byte(v, 0 if d.isdigit() else 1)
            v = add_str(v, d)
    return (((v << 1) & 0xFFFFFFFFFFFFFFFF) + (v >> 63)) & 0xFFFFFFFFFFFFFFFF


TYPES = {
    "map_update_t": map_update_t,
    "pose_t": pose_t,
    "path_t": path_t,
    "status_t": status_t,
    "command_t": command_t,
    "ack_t": ack_t,
}


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", sorted(TYPES))
def test_committed_python_has_the_fingerprint_of_its_lcm_file(name):
    text = (MESSAGES / "lcmtypes" / f"{name}.lcm").read_text()
    assert TYPES[name]._get_hash_recursive([]) == _fingerprint_of_lcm(text)


@pytest.mark.timeout(60)
@pytest.mark.skipif(not Path(LCM_GEN).exists(), reason="lcm-gen not installed (pip install lcm)")
def test_committed_python_is_lcm_gen_output(tmp_path):
    files = sorted((MESSAGES / "lcmtypes").glob("*.lcm"))
    assert len(files) == 6
    subprocess.run([LCM_GEN, "-p", "--ppath", str(tmp_path), *map(str, files)], check=True)
    made = sorted(p.name for p in (tmp_path / "hexdrake_lcm").glob("*.py"))
    committed = sorted(p.name for p in (MESSAGES / "hexdrake_lcm").glob("*.py"))
    assert made == committed
    for name in made:
        assert (tmp_path / "hexdrake_lcm" / name).read_text() == (
            MESSAGES / "hexdrake_lcm" / name
        ).read_text(), f"{name}: regenerate with lcm-gen -p --ppath hexdrake/messages"


def _command(kind=command_t.GOAL, goal=(1.0, 2.0)):
    c = command_t()
    c.id, c.station, c.kind, c.goal = 7, "op", kind, list(goal)
    return c


@pytest.mark.timeout(60)
def test_round_trip_of_each_type():
    p = pose_t()
    p.utime, p.position, p.quaternion = 1_500_000, [1.0, 2.0, 0.1], [1.0, 0.0, 0.0, 0.0]
    q = decode("pose", p.encode())
    assert q.utime == 1_500_000 and list(q.position) == [1.0, 2.0, 0.1]
    path = path_t()
    path.goal, path.n_points, path.points = [3.0, 4.0], 2, [[0.0, 0.0], [0.5, 0.25]]
    assert [list(x) for x in decode("path", path.encode()).points] == [[0.0, 0.0], [0.5, 0.25]]
    s = status_t()
    s.mode, s.goal, s.operator_result = "following", [math.nan, math.nan], "reached"
    assert decode("status", s.encode()).operator_result == "reached"
    c = decode("command", _command().encode())
    assert (c.id, c.kind, list(c.goal)) == (7, command_t.GOAL, [1.0, 2.0])
    a = ack_t()
    a.command_id, a.accepted, a.detail = 7, True, "saved map_52.npz"
    assert decode("ack", a.encode()).detail == "saved map_52.npz"


@pytest.mark.timeout(60)
def test_bad_messages_are_refused_with_a_reason():
    good = _command().encode()
    with pytest.raises(MessageError, match="truncated"):
        decode("command", good[:-5])
    with pytest.raises(MessageError, match="not a command_t"):
        decode("command", pose_t().encode())  # another type's fingerprint
    with pytest.raises(MessageError, match="not a"):
        decode("map", b"\x00" * 3)
    with pytest.raises(MessageError, match="goal must be finite"):
        decode("command", _command(goal=(math.nan, 1.0)).encode())
    with pytest.raises(MessageError, match="unknown kind"):
        decode("command", _command(kind=99).encode())
    bad_pose = pose_t()
    bad_pose.quaternion = [1.0, 0.0, 0.0, 0.0]
    bad_pose.position = [0.0, math.inf, 0.0]
    with pytest.raises(MessageError, match="position must be finite"):
        decode("pose", bad_pose.encode())
    with pytest.raises(MessageError, match="unknown channel"):
        split_channel("robot/telemetry")
    with pytest.raises(MessageError, match="not robot 'robot'"):
        split_channel("other/map", "robot")
    assert split_channel("robot/map", "robot") == "map"
    with pytest.raises(MessageError, match="unknown channel suffix"):
        decode("telemetry", good)
    # a map update whose size fields disagree with its arrays: LCM reads past the end
    m = map_update_t()
    m.resolution, m.tile_cells, m.height_step, m.window = 0.1, 8, 0.005, [0, 0, 2, 2]
    raw = bytearray(m.encode())
    with pytest.raises(MessageError):
        decode("map", bytes(raw[:-2]))
    m.resolution = math.nan
    with pytest.raises(MessageError, match="resolution must be finite"):
        decode("map", m.encode())
    # a window of 512 x 512 tiles (a team's whole world) decodes, one tile more does not
    m.resolution = 0.1
    m.window = [-256, -256, 512, 512]
    assert list(decode("map", m.encode()).window) == [-256, -256, 512, 512]
    m.window = [-256, -256, 513, 512]
    with pytest.raises(MessageError, match="at most 262144 tiles"):
        decode("map", m.encode())


@pytest.mark.timeout(30)
def test_robot_names():
    assert valid_robot_name("hexapod-1") == "hexapod-1"
    for bad in ("", "a/b", "x y", "a" * 65):
        with pytest.raises(ValueError, match="robot name"):
            valid_robot_name(bad)


@pytest.mark.timeout(30)
def test_station_refuses_garbage_with_a_logged_reason(caplog):
    import logging

    from hexdrake.runs.station import Station

    st = Station()
    with caplog.at_level(logging.WARNING, logger="hexdrake.sharing"):
        assert st.handle("robot/telemetry", b"x", 0.0) is None
        assert st.handle("other/pose", pose_t().encode(), 0.0) is None
        assert st.handle("robot/map", b"\x00\x01", 0.0) is None
        bad = pose_t()
        bad.position, bad.quaternion = [math.nan, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
        assert st.handle("robot/pose", bad.encode(), 0.0) is None
        good = pose_t()
        good.quaternion = [1.0, 0.0, 0.0, 0.0]
        assert st.handle("robot/pose", good.encode(), 0.0) == "pose"
    assert "unknown channel 'robot/telemetry'" in caplog.text
    assert "not robot 'robot'" in caplog.text and "position must be finite" in caplog.text
    assert len(st.receiver.stats.rejected) == 4 and st.pose is not None
