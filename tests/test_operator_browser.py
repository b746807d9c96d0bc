"""The operator station's Meshcat page in a real browser: headless Chromium (Debian's package,
driven over the DevTools protocol: tests/cdp_pipe.py) opens the station's page, which shows the
robot's status, presses Pause, and the robot pauses (its acknowledgement is on the page)."""

import re
import time

import pytest
from cdp_pipe import CHROMIUM, Chromium, click_control_js, control_labels_js
from test_operator_station import Proc, free_port, status


@pytest.mark.timeout(240)
@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (apt-get install chromium)")
def test_pause_pressed_in_the_station_page_pauses_the_robot(tmp_path):
    url = f"tcp://127.0.0.1:{free_port()}"
    robot = Proc(
        ["explore", "--scenario", "tiny", "--fidelity", "kinematic", "--localization", "truth",
         "--time-limit", "60", "--realtime-rate", "2", "--quiet", "--checkpoint-s", "0",
         "--share", url],
        tmp_path / "robot.err",
    )  # fmt: skip
    op = browser = None
    try:
        deadline = time.monotonic() + 120
        while "sharing:" not in (tmp_path / "robot.err").read_text():
            assert robot.p.poll() is None and time.monotonic() < deadline
            time.sleep(0.2)
        op = Proc(["operator", "--connect", url, "--meshcat", "--meshcat-port", "0"],
                  tmp_path / "operator.err", stdin=True)  # fmt: skip
        deadline = time.monotonic() + 60
        page = None
        while page is None:
            m = re.search(r"Meshcat: (http://\S+)", (tmp_path / "operator.err").read_text())
            page = m.group(1) if m else None
            assert time.monotonic() < deadline and op.p.poll() is None
            time.sleep(0.2)
        assert page.startswith("http://127.0.0.1:")
        status(op, r"^status (selecting|following) ", timeout=60)
        browser = Chromium(page)
        labels = browser.wait_for(
            f"(() => {{ const l = {control_labels_js()};"
            " return l.some(t => t.startsWith('status: ')) && l.includes('Pause') ? l : null; })()"
        )
        assert {"Go", "Pause", "Resume", "Save map", "Clear map", "Return to start"} <= set(labels)
        assert browser.evaluate(click_control_js("Pause"))
        k = int(op.wait_for(r"^sent (\d+) pause").group(1))
        op.wait_for(rf"^ack {k} pause: pause$", timeout=30)
        a = status(op, r"^status paused ")
        browser.wait_for(
            f"{control_labels_js()}.some(t => t.startsWith('ack {k} pause'))", timeout=10
        )
        browser.wait_for(f"{control_labels_js()}.some(t => t.startsWith('status: paused'))")
        browser.screenshot(tmp_path / "station.png")
        time.sleep(2.0)
        b = status(op, r"^status paused ")
        assert abs(a["xy"][0] - b["xy"][0]) + abs(a["xy"][1] - b["xy"][1]) < 0.01
    finally:
        if browser is not None:
            browser.close()
        if op is not None:
            op.stop()
        robot.stop()
