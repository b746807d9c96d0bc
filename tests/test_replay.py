"""The replay shows the run, not its end: read back from the recorded Meshcat animation, an early
time shows fewer known map cells than the end, the paths grow, and the final map appears at the
end; the page has a legend of the path colours."""

import base64
import re
import struct

import numpy as np
import pytest


def _unpack(b: bytes, i: int = 0):
    """Minimal msgpack decoder for Meshcat's commands: (value, next offset); ext -> (code, bytes)."""
    t = b[i]
    if t <= 0x7F:
        return t, i + 1
    if t >= 0xE0:
        return t - 0x100, i + 1
    if 0x80 <= t <= 0x8F or t in (0xDE, 0xDF):
        n, i = (t & 0x0F, i + 1) if t <= 0x8F else _length(b, i, 2 if t == 0xDE else 4)
        out = {}
        for _ in range(n):
            k, i = _unpack(b, i)
            out[k], i = _unpack(b, i)
        return out, i
    if 0x90 <= t <= 0x9F or t in (0xDC, 0xDD):
        n, i = (t & 0x0F, i + 1) if t <= 0x9F else _length(b, i, 2 if t == 0xDC else 4)
        out = []
        for _ in range(n):
            v, i = _unpack(b, i)
            out.append(v)
        return out, i
    if 0xA0 <= t <= 0xBF or t in (0xD9, 0xDA, 0xDB):
        n, i = (t & 0x1F, i + 1) if t <= 0xBF else _length(b, i, {0xD9: 1, 0xDA: 2, 0xDB: 4}[t])
        return b[i : i + n].decode(), i + n
    if t in (0xC4, 0xC5, 0xC6):
        n, i = _length(b, i, {0xC4: 1, 0xC5: 2, 0xC6: 4}[t])
        return b[i : i + n], i + n
    if t in (0xC7, 0xC8, 0xC9):
        n, i = _length(b, i, {0xC7: 1, 0xC8: 2, 0xC9: 4}[t])
        return (b[i], b[i + 1 : i + 1 + n]), i + 1 + n
    if 0xD4 <= t <= 0xD8:
        n = 1 << (t - 0xD4)
        return (b[i + 1], b[i + 2 : i + 2 + n]), i + 2 + n
    fixed = {0xC0: None, 0xC2: False, 0xC3: True}
    if t in fixed:
        return fixed[t], i + 1
    fmt = {0xCA: ">f", 0xCB: ">d", 0xCC: ">B", 0xCD: ">H", 0xCE: ">I", 0xCF: ">Q",
           0xD0: ">b", 0xD1: ">h", 0xD2: ">i", 0xD3: ">q"}[t]  # fmt: skip
    n = struct.calcsize(fmt)
    return struct.unpack(fmt, b[i + 1 : i + 1 + n])[0], i + 1 + n


def _length(b, i, n):
    return int.from_bytes(b[i + 1 : i + 1 + n], "big"), i + 1 + n


def _commands(html: str) -> list[dict]:
    out = []
    for m in re.finditer(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html):
        out.append(_unpack(base64.b64decode(m.group(1)))[0])
    return out


def _visibility(commands) -> tuple[dict, float]:
    """path -> sorted [(time s, visible)] from the set_animation command, and its fps."""
    (anim,) = [c for c in commands if c.get("type") == "set_animation"]
    tracks = {}
    fps = None
    for a in anim["animations"]:
        fps = a["clip"]["fps"]
        for track in a["clip"]["tracks"]:
            if track["name"] == ".visible":
                keys = [(k["time"] / fps, bool(k["value"])) for k in track["keys"]]
                tracks[a["path"]] = sorted(keys)
    return tracks, fps


def _visible_at(keys, t: float) -> bool:
    state = True
    for time, value in keys:
        if time <= t + 1e-9:
            state = value
    return state


@pytest.mark.timeout(300)
def test_replay_shows_the_map_growing_and_the_final_map_at_the_end():
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun, RunOptions
    from hexdrake.runs.meshcat import open_meshcat
    from hexdrake.scenarios import load_scenario
    from hexdrake.systems.map_visualizer import with_path_legend

    meshcat = open_meshcat(show=False)
    exp = build_exploration_diagram(
        load_scenario("tiny"), meshcat=meshcat, source="truth", fidelity="kinematic"
    )
    # the cameras render the terrain's original textures, the viewers a toned copy of the walls
    insp = exp.station.scene_graph.model_inspector()
    roles = {
        insp.GetName(g): (
            insp.GetIllustrationProperties(g) is not None,
            insp.GetPerceptionProperties(g) is not None,
        )
        for g in insp.GetAllGeometryIds()
        if insp.GetName(g).startswith("terrain_v")
    }
    assert roles == {"terrain_visual_0": (False, True), "terrain_view_0": (True, False)}
    run = ExplorationRun(exp, RunOptions(time_limit_s=16.0, catch_signals=False))
    exp.robot_visualizer.StartRecording()
    exp.visualizer.start_history(key_period_s=2.0)
    run.run()
    t_end = run.context.get_time()
    exp.visualizer.finish_history(t_end)
    exp.robot_visualizer.StopRecording()
    exp.robot_visualizer.PublishRecording()
    html = with_path_legend(meshcat.StaticHtml())
    assert "planned path" in html and "estimated path" in html and "true path" in html

    history = exp.visualizer.history
    assert len(history) >= 5
    tracks, _ = _visibility(_commands(html))
    maps = {kf.map_path: kf for kf in history if kf.map_path}

    def known_cells_at(t):
        shown = [p for p in maps if _visible_at(tracks["/drake/" + p], t)]
        assert len(shown) <= 1, shown  # one copy of the map at a time
        return sum(maps[p].known_cells for p in shown)

    early, late = history[1].time + 0.01, history[-1].time + 0.01
    assert 0 < known_cells_at(early) < known_cells_at(late)
    assert known_cells_at(0.0) == 0  # nothing known before the first map update
    # the final map and whole paths are hidden until the end, then shown
    for name in ("map", "true_path", "planned_path"):
        keys = tracks[f"/drake/exploration/{name}"]
        assert not _visible_at(keys, late) and _visible_at(keys, t_end)
    # the true path grows: more of its segments are shown late than early
    segs = [p for kf in history for p in kf.trail_paths if "true_path" in p]
    shown = [sum(_visible_at(tracks["/drake/" + p], t) for p in segs) for t in (early, late)]
    assert 0 < shown[0] < shown[1]
    # the recorded map copies hold the cells they claim: positions are float32 x, y, z
    sizes = {}
    for c in _commands(html):
        if c.get("type") == "set_object" and c.get("path", "").startswith(
            "/drake/exploration/replay/map/"
        ):
            geometry = c["object"]["geometries"][0]
            _, data = geometry["data"]["attributes"]["position"]["array"]
            sizes[c["path"]] = len(data) // 12
    assert sizes and all(sizes["/drake/" + p] == maps[p].known_cells for p in maps)
    assert np.all(np.diff([maps[p].known_cells for p in maps]) >= -50)  # grows (closures aside)
