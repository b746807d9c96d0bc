"""Map sharing inside one process: the exploration diagram publishes on a DrakeLcm("memq://"),
a station listens on it through a link that drops, duplicates and reorders messages and still
ends with the robot's map; a NaN command and a truncated one are refused with a logged reason
(the first answered with a refusal), neither side stops; the LCM log holds every message with
simulated timestamps. And the robot process's own Meshcat buttons (pause, save map, clear
map)."""

import logging

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm

from hexdrake.diagrams.exploration import build_exploration_diagram
from hexdrake.messages import command_t
from hexdrake.runs.exploration import ExplorationRun, RunOptions
from hexdrake.runs.sharing import RobotLink
from hexdrake.runs.station import Station, read_log
from hexdrake.scenarios import load_scenario


def _msgpack_button(name: str) -> bytes:
    """The browser's websocket message for a button press, {"type": "button", "name": name},
    in msgpack (fixmap of two fixstr pairs)."""

    def s(x: str) -> bytes:
        b = x.encode()
        assert len(b) < 32
        return bytes([0xA0 | len(b)]) + b

    return bytes([0x82]) + s("type") + s("button") + s("name") + s(name)


@pytest.mark.timeout(300)
def test_lossy_link_converges_bad_commands_are_refused_and_the_log_reads_back(tmp_path, caplog):
    s = load_scenario("tiny")
    lcm = DrakeLcm("memq://")
    exp = build_exploration_diagram(s, fidelity="kinematic", source="truth", sharing_lcm=lcm)
    run = ExplorationRun(exp, RunOptions(time_limit_s=30, catch_signals=False))
    link = RobotLink(lcm, "robot", log_path=tmp_path / "run.lcmlog")
    run.step_hooks.append(link.pump)
    run.chunk_hooks.append(link.serve)
    station = Station()
    rng = np.random.default_rng(3)
    delayed: list = []
    dropped = {"n": 0}

    def relay(ch, data):  # robot -> station: 15 % dropped, 10 % twice, 20 % a second late
        if ch.endswith("/command"):
            return
        if rng.random() < 0.15 and run.context.get_time() < 20:
            dropped["n"] += 1
            return
        t = run.context.get_time()
        delayed.append((t + (1.0 if rng.random() < 0.2 else 0.0), ch, bytes(data)))
        if rng.random() < 0.1:
            delayed.append((t + 0.5, ch, bytes(data)))

    lcm.SubscribeAllChannels(relay)
    sent_bad = []

    def station_side(r):
        t = r.context.get_time()
        for item in sorted([d for d in delayed if d[0] <= t]):
            station.handle(item[1], item[2], t)
        delayed[:] = [d for d in delayed if d[0] > t]
        for c in station.requests(t):  # resend / refresh back to the robot
            lcm.Publish("robot/command", c.encode())
        if t >= 10 and not sent_bad:
            bad = station.command("pause")
            bad.kind, bad.goal = command_t.GOAL, [float("nan"), 1.0]
            lcm.Publish("robot/command", bad.encode())
            lcm.Publish("robot/command", station.command("pause").encode()[:-3])  # truncated
            sent_bad.append(bad.id)

    run.chunk_hooks.append(station_side)
    with caplog.at_level(logging.WARNING, logger="hexdrake.sharing"):
        result = run.run()
    assert result.metrics["status"] in ("time_limit", "complete"), result.metrics.get("error")
    link.flush(run)
    for _ in range(3):  # deliver what is still on its way and answer the last requests
        station_side(run)
        run.context.SetTime(run.context.get_time() + 1.5)
        link.serve(run)
        link.flush(run)
    station_side(run)
    link.close()
    assert dropped["n"] > 5 and station.receiver.stats.duplicates > 0
    robot = run.live_map()
    b = robot.known_bounds()
    A, B = robot.dense(*b), station.receiver.to_map().dense(*b)
    known = np.isfinite(A.elevation)
    assert np.array_equal(known, np.isfinite(B.elevation))
    assert np.max(np.abs(A.elevation[known] - B.elevation[known])) <= 0.0025 + 1e-6
    assert np.array_equal(A.cell_class, B.cell_class)
    # the refusals: logged with the reason; the NaN goal answered as refused
    text = caplog.text
    assert "goal must be finite" in text and "truncated" in text
    refusal = station.ack_of(sent_bad[0])
    assert refusal is not None and not refusal.accepted and "finite" in refusal.detail
    # the log: every channel, simulated microseconds, readable by lcm.EventLog
    import lcm as lcm_py

    events = list(lcm_py.EventLog(str(tmp_path / "run.lcmlog"), "r"))
    chans = {e.channel for e in events}
    assert {"robot/map", "robot/pose", "robot/path", "robot/status", "robot/ack"} <= chans
    assert "robot/command" in chans
    stamps = np.array([e.timestamp for e in events])
    assert np.all(np.diff(stamps) >= 0) and stamps[-1] <= 36e6
    pose_t = np.array([e.timestamp for e in events if e.channel == "robot/pose"]) / 1e6
    assert np.allclose(np.diff(pose_t)[:50], 0.2, atol=0.01)  # pose at 5 Hz of simulated time
    replayed = Station(answer=False)
    read_log(tmp_path / "run.lcmlog", replayed)
    assert replayed.receiver.known_cells() == np.count_nonzero(known)


@pytest.mark.timeout(300)
def test_robot_process_meshcat_buttons_pause_save_and_clear(tmp_path):
    from hexdrake.runs.meshcat import open_meshcat

    meshcat = open_meshcat(show=False)
    s = load_scenario("tiny")
    exp = build_exploration_diagram(s, meshcat=meshcat, fidelity="kinematic", source="truth")
    run = ExplorationRun(
        exp, RunOptions(time_limit_s=14, out_dir=str(tmp_path), catch_signals=False)
    )
    seen = {"paused_at": None, "paused_polls": 0, "tiles_before": None, "tiles_after": None}
    clicks = dict.fromkeys(("Pause / resume", "Save map", "Clear map"), 0)

    def press(name):  # as the page does, and wait until the server has counted it
        import time

        meshcat._InjectWebsocketMessage(_msgpack_button(name))
        clicks[name] += 1
        for _ in range(200):
            if meshcat.GetButtonClicks(name) == clicks[name]:
                return
            time.sleep(0.01)
        raise AssertionError(f"the click on {name!r} was not counted")

    def script(r):  # called before the run serves the buttons, paused or not
        t = r.context.get_time()
        if seen["paused_at"] is None:
            if t >= 6:
                seen["paused_at"] = t
                press("Pause / resume")
        elif seen["paused_polls"] < 10:
            assert t == seen["paused_at"]  # paused: the simulation does not advance
            seen["paused_polls"] += 1
            if seen["paused_polls"] == 10:
                seen["tiles_before"] = r.live_map().tile_count
                press("Save map")
                press("Clear map")
        elif seen["tiles_after"] is None:
            assert t == seen["paused_at"]
            seen["tiles_after"] = r.live_map().tile_count
            press("Pause / resume")

    run.chunk_hooks.append(script)
    result = run.run()
    assert result.metrics["status"] in ("time_limit", "complete")
    assert seen["paused_polls"] == 10
    saved = list(tmp_path.glob("map_t*.hxmap"))
    assert len(saved) == 1
    from hexdrake.mapping.elevation_map import ElevationMap

    assert ElevationMap.load(saved[0]).tile_count == seen["tiles_before"] > 10
    assert seen["tiles_after"] == 0  # cleared, the next update not yet in


@pytest.mark.timeout(300)
def test_station_side_drake_systems_latest_pose_and_every_map_update():
    """A station diagram on the robot's DrakeLcm: Drake's LcmSubscriberSystem keeps the latest
    pose only, the LcmQueueReceiver keeps every map update, in order."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem

    from hexdrake.messages import pose_t
    from hexdrake.systems.lcm_queue_receiver import LcmQueueReceiver

    lcm = DrakeLcm("memq://")
    b = DiagramBuilder()
    b.AddSystem(LcmInterfaceSystem(lcm))
    pose_sub = b.AddSystem(LcmSubscriberSystem.Make("robot/pose", pose_t, lcm))
    maps = b.AddSystem(LcmQueueReceiver(lcm, "robot/map", "map", period_s=0.5, keep=1000))
    station = b.Build()
    st_sim = Simulator(station)
    st_sim.Initialize()
    s = load_scenario("tiny")
    exp = build_exploration_diagram(s, fidelity="kinematic", source="truth", sharing_lcm=lcm)
    run = ExplorationRun(exp, RunOptions(time_limit_s=6, catch_signals=False))
    run.run()  # the robot's command receiver pumps the DrakeLcm: messages reach both
    st_sim.AdvanceTo(1.0)
    st_ctx = st_sim.get_context()
    pose = pose_sub.get_output_port().Eval(pose_sub.GetMyContextFromRoot(st_ctx))
    X = exp.diagram.GetOutputPort("pose_estimate").Eval(run.context)
    assert np.allclose(pose.position, X.translation(), atol=0.05)  # the latest pose only
    got = maps.GetOutputPort("messages").Eval(maps.GetMyContextFromRoot(st_ctx))
    seqs = [m.seq for _, m in got]
    assert seqs == list(range(len(seqs))) and len(seqs) >= 6  # every update, in order
