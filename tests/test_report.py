"""What a run hands back: report.html, the pictures (map, trajectory, errors, coverage), coverage
over time, the scenario as run, `hexdrake report DIR`, and progress output that a log can read."""

import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hexdrake.cli import main as cli_main
from hexdrake.commands.progress import ProgressPrinter, eta_s, format_duration, progress_fraction
from hexdrake.evaluation.exploration import TruthGrid, error_cells, score_map
from hexdrake.evaluation.plots import _nice_length, position_errors
from hexdrake.evaluation.report import build_report
from hexdrake.mapping.layers import CellClass, DenseLayers

ROOT = Path(__file__).resolve().parent.parent
PICTURES = ("map.png", "trajectory.png", "errors.png", "coverage.png")
C = CellClass


# -- hand-built cases ---------------------------------------------------------------------------
def _layers(cls, elev, origin=(0.0, 0.0), res=0.1):
    cls = np.asarray(cls, dtype=np.uint8)
    return DenseLayers(
        np.asarray(elev, float), np.zeros(cls.shape), cls, np.zeros(cls.shape), origin, res
    )


@pytest.mark.timeout(30)
def test_error_cells_are_the_cells_the_scores_count():
    # Truth: a 4 x 4 floor at 0 m with a wall column i = 3 (1 m high); reachable: i <= 1.
    heights = np.zeros((4, 4))
    heights[3, :] = 1.0
    trav = heights < 0.5
    truth = TruthGrid(heights, trav, np.array([0.0, 0.0]), 0.1)
    reachable = np.zeros((4, 4), dtype=bool)
    reachable[:2, :] = True
    # The map is shifted by one cell in x (origin 0.1): its i = 0..3 are truth i = 1..4; truth
    # has no i = 4, so the map's last row is outside and counts in nothing.
    cls = np.full((4, 4), C.TRAVERSABLE)
    cls[0, 0] = C.UNKNOWN  # truth (1, 0): not compared
    cls[0, 1] = C.UNTRAVERSABLE  # truth (1, 1) is floor: a false untraversable
    cls[2, 2] = C.TRAVERSABLE  # truth (3, 2) is the wall: a missed untraversable
    cls[2, 3] = C.UNTRAVERSABLE  # truth (3, 3): the wall, right
    elev = np.full((4, 4), 0.02)  # 2 cm above the floor everywhere...
    elev[0, 0] = np.nan
    elev[2, :] = 1.0  # ...and the wall row at its true height
    layers = _layers(cls, elev, origin=(0.1, 0.0))
    cells = error_cells(layers, truth, reachable)
    # Ground = the traversable component the reachable area lies in: truth i = 0..2, i.e. the
    # map's rows 0 and 1 (row 0 minus its unknown cell).
    expected_err = np.full((4, 4), np.nan)
    expected_err[0, 1:] = 0.02
    expected_err[1, :] = 0.02
    np.testing.assert_allclose(cells.height_error, expected_err)
    compared = np.zeros((4, 4), dtype=bool)
    compared[:3, :] = True
    compared[0, 0] = False
    np.testing.assert_array_equal(cells.compared, compared)
    assert np.argwhere(cells.false_untraversable).tolist() == [[0, 1]]
    assert np.argwhere(cells.missed_untraversable).tolist() == [[2, 0], [2, 1], [2, 2]]
    s = score_map(layers, truth, reachable)
    assert s.map_rmse_m == pytest.approx(0.02)
    assert s.misclassified_fraction == pytest.approx(4 / 11)


@pytest.mark.timeout(30)
def test_position_error_of_a_constant_offset_and_the_scale_bar():
    t = np.linspace(0.0, 10.0, 101)
    p = np.column_stack([0.1 * t, np.zeros_like(t), np.zeros_like(t)])
    est_t = np.linspace(-1.0, 11.0, 50)  # partly outside the true span: those are left out
    est_p = np.column_stack([0.1 * est_t + 0.03, np.full_like(est_t, 0.04), np.zeros_like(est_t)])
    tt, e = position_errors(t, p, est_t, est_p)
    assert tt.min() >= 0.0 and tt.max() <= 10.0 and len(tt) == np.sum((est_t >= 0) & (est_t <= 10))
    np.testing.assert_allclose(e, 0.05, atol=1e-12)
    assert [_nice_length(x) for x in (4.0, 24.0, 0.9, 12.0)] == [0.5, 2.0, 0.1, 2.0]


@pytest.mark.timeout(30)
def test_progress_fraction_eta_and_plain_lines_on_a_pipe():
    assert progress_fraction(30, 300, 0.5) == 0.5  # coverage leads
    assert progress_fraction(240, 300, 0.5) == pytest.approx(0.8)  # the time limit leads
    # 100 s simulated in 50 s of wall time: 200 s left to the limit take 100 s; coverage 0.8
    # growing as it did would take 50 * 0.2 / 0.8 = 12.5 s.
    assert eta_s(100, 300, 50, None) == pytest.approx(100.0)
    assert eta_s(100, 300, 50, 0.8) == pytest.approx(12.5)
    assert [format_duration(s) for s in (12.4, 185, 3720)] == ["12 s", "3 min 05 s", "1 h 02 min"]
    pipe = io.StringIO()  # not a terminal
    p = ProgressPrinter(pipe, every_s=3600.0)
    fig = {"sim_time_s": 10.0, "time_limit_s": 100.0, "wall_time_s": 5.0, "coverage": 0.25}
    p(fig)
    p(fig | {"sim_time_s": 20.0})  # within every_s of the first: not printed
    p.close()
    text = pipe.getvalue()
    assert "\r" not in text and text.count("\n") == 1
    assert "25%" in text and "2.0x real time" in text and "coverage" in text

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    p = ProgressPrinter(tty)
    p(fig)
    p(fig | {"sim_time_s": 20.0})
    p.close()
    assert tty.getvalue().count("\r") == 2 and tty.getvalue().endswith("\n")


@pytest.mark.timeout(30)
def test_report_from_files_escapes_embeds_and_links(tmp_path, capsys):
    from matplotlib import pyplot as plt

    metrics = {
        "scenario": "hand<made>",
        "status": "complete",
        "seed": 7,
        "fidelity": "kinematic",
        "localization": "truth",
        "coverage": 0.987,
        "map_rmse_m": 0.0123,
        "falls": 0,
        "modules": {"mapping": {"rate_hz": 5.0, "mean_ms": 3.25, "max_ms": 9.0,
                                "wall_share": 0.25, "systems": ["mapper"]}},
    }  # fmt: skip
    (tmp_path / "metrics.json").write_text(json.dumps(metrics))
    fig = plt.figure(figsize=(1, 1))
    fig.savefig(tmp_path / "map.png")
    plt.close(fig)
    (tmp_path / "scenario.yaml").write_text("name: x  # <script>alert(1)</script>\n")
    page = build_report(tmp_path)
    assert "hand&lt;made&gt;" in page and "<made>" not in page
    assert "&lt;script&gt;" in page and "<script>" not in page
    assert page.count("data:image/png;base64,") == 1  # only the pictures that exist
    assert "1.23 cm" in page and "0.987" in page and "seed 7" in page
    assert "3.25" in page and "25.0 %" in page
    assert "replay.html" not in page  # not written, not linked
    (tmp_path / "replay.html").write_text("<html></html>")
    assert "<a href='replay.html'>" in build_report(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli_main(["report", str(empty)]) == 2
    assert "no metrics.json" in capsys.readouterr().err


# -- one tiny run, its files and its page ---------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "run"
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    proc = subprocess.run(
        [sys.executable, "-m", "hexdrake", "explore", "--scenario", "tiny", "--fidelity",
         "kinematic", "--seed", "1", "--time-limit", "20", "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=400, env=env, cwd=out.parent,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


@pytest.mark.timeout(420)
@pytest.mark.timeout(30)
def test_report_refuses_metrics_that_are_not_a_run_s(tmp_path, capsys):
    from hexdrake.cli import main

    for text, message in (("[1, 2]", "not a run's metrics (a JSON object), but a list"),
                          ("{", "not valid JSON")):  # fmt: skip
        (tmp_path / "metrics.json").write_text(text)
        assert main(["report", str(tmp_path)]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "report.html").exists()


def test_tiny_run_writes_the_report_and_pictures(tiny_run):
    from matplotlib import image

    out, proc = tiny_run
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    assert metrics["seed"] == 1
    for name in PICTURES:
        img = image.imread(out / name)
        assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 600, name
        assert img[..., :3].std() > 0.05, f"{name} is blank"
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(PICTURES)
    assert "<a href='replay.html'>" in page and (out / "replay.html").is_file()
    assert "Per-module timing" in page and "mapping" in page
    assert "--seed 1" in page  # the command line
    # Coverage over time: sampled from t = 0 to the end, and its last sample is the final score.
    rows = np.loadtxt(out / "coverage.csv", delimiter=",", skiprows=1, ndmin=2)
    t, cov = rows[:, 0], rows[:, 2]
    assert t[0] == 0.0 and cov[0] == 0.0 and np.all(np.diff(t) > 0)
    assert t[-1] == pytest.approx(metrics["exploration_time_s"], abs=1e-3)
    assert cov[-1] == pytest.approx(metrics["coverage"], abs=1e-4)
    # The scenario as run loads again with the run's overrides.
    from hexdrake.scenarios import load_scenario

    s = load_scenario(str(out / "scenario.yaml"))
    assert s.name == "tiny" and s.simulation.fidelity == "kinematic"
    assert s.sensors.tracking.seed == 1002
    info = json.loads((out / "run_info.json").read_text())
    assert info["versions"]["drake"] and "explore --scenario tiny" in info["command"]


@pytest.mark.timeout(420)
def test_progress_to_a_pipe_has_no_carriage_return(tiny_run):
    _, proc = tiny_run
    assert "\r" not in proc.stderr
    lines = [x for x in proc.stderr.splitlines() if "real time" in x and "ETA" in x]
    assert lines, proc.stderr[-2000:]


@pytest.mark.timeout(420)
def test_hexdrake_report_regenerates_the_page(tiny_run, capsys):
    out, _ = tiny_run
    before = (out / "report.html").read_text()
    (out / "report.html").unlink()
    assert cli_main(["report", str(out)]) == 0
    assert (out / "report.html").read_text() == before


CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(n)), None)  # fmt: skip


@pytest.mark.timeout(420)
@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (apt-get install chromium)")
def test_report_renders_in_headless_chromium_with_its_images(tiny_run, tmp_path):
    out, _ = tiny_run
    # A copy of the page, in the same folder, that records after loading how each image decoded.
    probe = out / "report_probe.html"
    script = (
        "<script>document.body.setAttribute('data-images', Array.from(document.images)"
        ".map(i => i.complete ? i.naturalWidth + 'x' + i.naturalHeight : 'pending')"
        ".join(' '));</script></body>"
    )
    probe.write_text((out / "report.html").read_text().replace("</body>", script))
    try:
        proc = subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
             f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", probe.as_uri()],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        probe.unlink()
    assert proc.returncode == 0, proc.stderr[-2000:]
    import re

    found = re.search(r'data-images="([^"]*)"', proc.stdout)
    assert found, proc.stdout[-2000:]
    sizes = found.group(1).split()
    assert len(sizes) == len(PICTURES)
    for s in sizes:
        w, h = (int(x) for x in s.split("x"))
        assert w > 600 and h > 300, sizes


@pytest.mark.timeout(300)
def test_keep_serving_keeps_the_page_until_ctrl_c(tmp_path):
    import re
    import signal
    import time
    import urllib.request

    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "hexdrake", "explore", "--scenario", "tiny", "--fidelity",
         "kinematic", "--localization", "truth", "--time-limit", "2", "--quiet",
         "--keep-serving"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path,
        # Ctrl-C as a terminal delivers it, whatever this process's disposition (an ignored
        # SIGINT is inherited, and Python then leaves it ignored)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        lines = []
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            if "until Ctrl-C" in line:
                break
        found = re.search(r"Meshcat still at (http://\S+) until Ctrl-C", "".join(lines))
        assert found, "".join(lines)[-2000:]
        assert proc.poll() is None  # the run is over, the process still serves
        direct = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # loopback only
        with direct.open(found.group(1), timeout=10) as r:
            assert r.status == 200 and b"meshcat" in r.read().lower()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    assert "Meshcat closed" in err and "status" in out
