"""`hexdrake batch` on a local Ray (2 CPUs, started once for the module): 4 tiny kinematic runs
to `complete` with summary.csv, summary.json and report.html (rendered in headless Chromium),
resume, a failing run recorded among completing ones, --timeout-s, loopback-only servers, and
the checks that refuse a batch before anything starts."""

import csv
import dataclasses
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from hexdrake.cli import main as cli_main  # noqa: E402
from hexdrake.evaluation.batch_summary import mean_ci, numeric_metrics  # noqa: E402
from hexdrake.runs import batch  # noqa: E402
from hexdrake.scenarios import SCENARIO_DIR, Scenario  # noqa: E402

JSON_KEYS = {"runs", "completed", "failed", "skipped", "wall_time_s", "runs_wall_time_s",
             "summary_csv", "report_html"}  # fmt: skip
CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(n)), None)  # fmt: skip


# -- pure parts -----------------------------------------------------------------------------------
@pytest.mark.timeout(30)
def test_seeds_take_ranges_and_lists():
    assert batch.parse_seeds("1-10") == list(range(1, 11))
    assert batch.parse_seeds("13,21,34,55,89") == [13, 21, 34, 55, 89]
    assert batch.parse_seeds("1-3, 7, 2") == [1, 2, 3, 7]
    for bad in ("", "a", "3-1", "1-2-3"):
        with pytest.raises(batch.BatchError, match="--seeds"):
            batch.parse_seeds(bad)


@pytest.mark.timeout(30)
def test_settings_slug_is_the_non_default_settings_and_a_hash_of_all():
    defaults = {"fidelity": "dynamic", "localization": "tracking", "robots": 1}
    plain = batch.settings_slug(dict(defaults), defaults)
    assert re.fullmatch(r"default_[0-9a-f]{8}", plain)
    s = batch.settings_slug({**defaults, "fidelity": "kinematic", "mapping.resolution": 0.1},
                            defaults)  # fmt: skip
    assert s.startswith("kinematic_mapping.resolution-0.1_")
    other = batch.settings_slug({**defaults, "fidelity": "kinematic", "mapping.resolution": 0.2},
                                defaults)  # fmt: skip
    assert other != s and other.startswith("kinematic_mapping.resolution-0.2_")


@pytest.mark.timeout(30)
def test_mean_and_confidence_interval_by_hand():
    # [1, 2, 3, 4]: mean 2.5, s = sqrt(5/3); t(0.975, 3) = 3.182446 from the t table
    r = mean_ci([1.0, 2.0, 3.0, 4.0])
    half = 3.182446 * math.sqrt(5 / 3) / 2
    assert r["n"] == 4 and r["mean"] == pytest.approx(2.5)
    assert r["std"] == pytest.approx(math.sqrt(5 / 3))
    assert r["ci95"] == pytest.approx([2.5 - half, 2.5 + half], abs=1e-5)
    assert mean_ci([7.0]) == {"n": 1, "mean": 7.0, "std": None, "ci95": None}
    assert mean_ci([None, float("nan")])["n"] == 0


@pytest.mark.timeout(30)
def test_numeric_metrics_are_flattened():
    m = {"status": "complete", "coverage": 0.9, "falls": 0, "slam": {"submaps": 3, "ok": True},
         "modules": {"mapping": {"mean_ms": 4.5, "systems": ["a"]}}, "map_rmse_m": None}  # fmt: skip
    assert numeric_metrics(m) == {"coverage": 0.9, "falls": 0.0, "slam.submaps": 3.0,
                                  "slam.ok": 1.0, "modules.mapping.mean_ms": 4.5}  # fmt: skip


@pytest.mark.timeout(120)
def test_unknown_scenario_or_key_fails_before_anything_starts(tmp_path, capsys, monkeypatch):
    out = tmp_path / "batch"

    def no_ray(*a, **k):
        raise AssertionError("Ray was started for a batch that must be refused")

    monkeypatch.setattr(batch, "connect_ray", no_ray)
    assert cli_main(["batch", "--scenarios", "tiny,no-such-place", "--seeds", "1", "--out",
                     str(out)]) == 2  # fmt: skip
    assert "no-such-place" in capsys.readouterr().err
    assert cli_main(["batch", "--scenarios", "tiny", "--seeds", "1-2", "--set",
                     "mapping.resolutoin=0.1", "--out", str(out)]) == 2  # fmt: skip
    assert "mapping.resolutoin" in capsys.readouterr().err
    assert cli_main(["batch", "--scenarios", "tiny", "--seeds", "1", "--set",
                     "mapping.resolution=fine", "--out", str(out)]) == 2  # fmt: skip
    assert "mapping.resolution" in capsys.readouterr().err
    # a team whose second robot would start on the first (multi.offsets: 0.1 m ahead)
    assert cli_main(["batch", "--scenarios", "tiny", "--seeds", "1", "--robots", "1,2",
                     "--set", "multi.offsets=[[0.1, 0.0]]", "--out", str(out)]) == 2  # fmt: skip
    assert "--robots 2: tiny: robot robot2 starts 0.10 m from robot" in capsys.readouterr().err
    assert cli_main(["batch", "--scenarios", "tiny", "--seeds", "1", "--robots", "9",
                     "--fidelity", "kinematic", "--out", str(out)]) == 2  # fmt: skip
    assert "at most 6 robots" in capsys.readouterr().err
    assert cli_main(["batch", "--scenarios", "tiny", "--seeds", "1", "--fidelity", "kinematic",
                     "--localization", "vo_fused", "--out", str(out)]) == 2  # fmt: skip
    assert "vo_fused" in capsys.readouterr().err
    assert not out.exists()  # nothing laid out, no Ray started


# -- on Ray ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def local_ray():
    """One local Ray with 2 CPUs for the module, started as `hexdrake batch` starts it."""
    if ray.is_initialized():
        ray.shutdown()
    import signal

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    assert batch.connect_ray(None, 2)
    yield
    batch.shutdown_ray()
    # ray.init's own handlers do not outlive the batch: a later Ctrl-C is this process's again
    assert {s: signal.getsignal(s) for s in before} == before


@pytest.fixture(scope="module")
def four_tiny(local_ray, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "four"
    argv = ["batch", "--scenarios", "tiny", "--seeds", "1-4", "--fidelity", "kinematic",
            "--out", str(out), "--workers", "2", "--json"]  # fmt: skip
    return out, argv, _run(argv)


def _run(argv) -> tuple[int, dict]:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = cli_main(argv)
    last = buf.getvalue().strip().splitlines()[-1]
    return code, json.loads(last)


@pytest.mark.timeout(600)
def test_four_tiny_kinematic_runs_complete(four_tiny):
    out, _, (code, js) = four_tiny
    assert code == 0
    assert set(js) == JSON_KEYS
    assert (js["runs"], js["completed"], js["failed"], js["skipped"]) == (4, 4, 0, 0)
    assert 0 < js["runs_wall_time_s"] <= js["wall_time_s"]
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert len(rows) == 4
    assert sorted(int(r["seed"]) for r in rows) == [1, 2, 3, 4]
    assert {r["status"] for r in rows} == {"complete"}
    assert {r["fidelity"] for r in rows} == {"kinematic"}
    for r in rows:
        folder = out / r["folder"]
        assert re.fullmatch(r"runs/tiny/kinematic_[0-9a-f]{8}/seed\d", r["folder"])
        m = json.loads((folder / "metrics.json").read_text())
        assert m["status"] == "complete" and m["seed"] == int(r["seed"])
        assert float(r["coverage"]) == pytest.approx(m["coverage"])
        for name in ("map.npz", "trajectory_true.tum", "replay.html", "report.html"):
            assert (folder / name).is_file(), name
    # the seeds reseed the sensor noise: the estimated paths differ
    assert len({r["ate_t_mean_m"] for r in rows}) == 4
    # summary.json: the group's statistics, against the rows' own numbers
    (g,) = json.loads((out / "summary.json").read_text())["groups"]
    cov = np.array([float(r["coverage"]) for r in rows])
    c = g["metrics"]["coverage"]
    assert g["runs"] == 4 and c["n"] == 4
    assert c["mean"] == pytest.approx(cov.mean(), abs=1e-6)
    assert c["std"] == pytest.approx(cov.std(ddof=1), abs=1e-6)
    assert c["ci95"][0] < c["mean"] < c["ci95"][1]


@pytest.mark.timeout(120)
def test_ray_started_here_listens_on_loopback_only(local_ray):
    assert batch.local_node_ips() == ["127.0.0.1"]
    addresses = _listening_addresses_of_descendants(os.getpid())
    assert addresses, "found no listening socket of Ray's processes"
    assert all(a in ("127.0.0.1", "::1", "::ffff:127.0.0.1") for a in addresses), addresses


@pytest.mark.timeout(300)
def test_a_second_invocation_runs_nothing_new(four_tiny):
    out, argv, _ = four_tiny
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/*/metrics.json")}
    code, js = _run(argv)
    assert code == 0
    assert (js["runs"], js["completed"], js["failed"], js["skipped"]) == (4, 0, 0, 4)
    assert js["runs_wall_time_s"] == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert len(list(csv.DictReader(open(out / "summary.csv")))) == 4


@pytest.mark.timeout(300)
@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (apt-get install chromium)")
def test_report_renders_in_headless_chromium_with_its_plots(four_tiny, tmp_path):
    out, _, _ = four_tiny
    page = (out / "report.html").read_text()
    assert "http://" not in page and "https://" not in page  # readable offline
    assert page.count("data:image/png;base64,") >= 3  # coverage, map RMSE, exploration time
    probe = out / "report_probe.html"
    script = (
        "<script>document.body.setAttribute('data-images', Array.from(document.images)"
        ".map(i => i.complete ? i.naturalWidth + 'x' + i.naturalHeight : 'pending')"
        ".join(' '));</script></body>"
    )
    probe.write_text(page.replace("</body>", script))
    try:
        proc = subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
             f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", probe.as_uri()],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        probe.unlink()
    assert proc.returncode == 0, proc.stderr[-2000:]
    found = re.search(r'data-images="([^"]*)"', proc.stdout)
    assert found, proc.stdout[-2000:]
    sizes = found.group(1).split()
    assert len(sizes) >= 3
    for s in sizes:
        w, h = (int(x) for x in s.split("x"))
        assert w > 300 and h > 300, sizes
    assert "seed4" in proc.stdout and "tiny" in proc.stdout


def failing_scenario(tmp_path: Path) -> Path:
    """tiny, made to fail: a stage that raises mid-run (the scenario's `faults:` section) where
    the schema has it, else a start whose legs stand over the terrain's edge (refused when the
    worker builds the diagram)."""
    text = (SCENARIO_DIR / "tiny.yaml").read_text().replace("name: tiny", "name: tiny-faulty")
    if "faults" in {f.name for f in dataclasses.fields(Scenario)}:
        text += "faults:\n  stage_raises:\n    stage: path_follower\n    at_s: 4.0\n"
    else:
        text = text.replace("start: [1.0, 1.0, 0.0]", "start: [3.95, 2.95, 0.0]")
    p = tmp_path / "tiny-faulty.yaml"
    p.write_text(text)
    return p


@pytest.mark.timeout(600)
def test_a_failing_run_is_recorded_while_the_others_complete(local_ray, tmp_path):
    out = tmp_path / "mixed"
    faulty = failing_scenario(tmp_path)
    argv = ["batch", "--scenarios", f"tiny,{faulty}", "--seeds", "7", "--fidelity",
            "kinematic", "--out", str(out), "--json"]  # fmt: skip
    code, js = _run(argv)
    assert code == 1
    assert (js["runs"], js["completed"], js["failed"]) == (2, 1, 1)
    rows = {r["scenario"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert rows["tiny"]["status"] == "complete"
    bad = rows["tiny-faulty"]
    assert bad["status"] == "error" and bad["error"]
    record = json.loads((out / bad["folder"] / batch.RUN_RECORD).read_text())
    assert record["status"] == "error" and record["error"] == bad["error"]
    assert record["log_tail"].strip()
    page = (out / "report.html").read_text()
    assert "Failed runs (1)" in page and "tiny-faulty" in page
    (g_ok,) = [g for g in json.loads((out / "summary.json").read_text())["groups"]
               if g["scenario"] == "tiny"]  # fmt: skip
    assert g_ok["failed"] == 0 and g_ok["metrics"]["coverage"]["n"] == 1


@pytest.mark.timeout(300)
def test_a_run_past_its_timeout_is_recorded_and_retried_next_time(local_ray, tmp_path):
    out = tmp_path / "slowpoke"
    argv = ["batch", "--scenarios", "tiny", "--seeds", "1", "--fidelity", "kinematic",
            "--timeout-s", "1", "--out", str(out), "--json"]  # fmt: skip
    code, js = _run(argv)
    assert code == 1 and js["failed"] == 1 and js["completed"] == 0
    (row,) = csv.DictReader(open(out / "summary.csv"))
    assert row["status"] == "timeout" and "--timeout-s 1" in row["error"]
    m = json.loads((out / row["folder"] / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["interrupted_by"] == "timeout"
    assert batch.final_metrics(out / row["folder"]) is None  # not final: the next run retries


def _listening_addresses_of_descendants(root: int) -> list[str]:
    """Local addresses of the listening TCP sockets held by `root`'s descendant processes (read
    from /proc: socket inodes of their file descriptors against /proc/net/tcp and tcp6)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    pids, stack = set(), [root]
    while stack:
        for c in children.get(stack.pop(), []):
            if c not in pids:
                pids.add(c)
                stack.append(c)
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                link = os.readlink(fd)
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    out = []
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A: LISTEN
                continue
            out.append(_address(f[1].split(":")[0], v6))
    return out


def _address(hexaddr: str, v6: bool) -> str:
    import ipaddress

    raw = bytes.fromhex(hexaddr)
    if not v6:
        return str(ipaddress.IPv4Address(raw[::-1]))
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
    a = ipaddress.IPv6Address(words)
    return f"::ffff:{a.ipv4_mapped}" if a.ipv4_mapped else str(a)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))


@pytest.mark.timeout(300)
def test_a_worker_without_the_drivers_folder_sends_the_files_back(tmp_path):
    """A worker on another machine does not see the driver's marker: it writes to a folder of
    its own and returns the files, which the driver writes into DIR (run in-process here)."""
    plan = batch.plan_batch(["tiny"], [3], fidelities=["kinematic"])
    (spec,) = plan.runs
    out, token = batch.prepare_out_dir(tmp_path / "driver")
    job = {"spec": dataclasses.asdict(spec), "scenario": plan.scenarios["tiny"],
           "out_root": str(out), "token": "not-" + token, "timeout_s": 1.0, "command": None}  # fmt: skip
    saved = dict(os.environ)
    try:
        rec = batch.execute_run(job)
    finally:  # the worker's one-thread settings stay out of this process
        os.environ.clear()
        os.environ.update(saved)
    assert rec["direct"] is False and rec["status"] == "timeout"
    assert not (out / spec.folder).exists()  # nothing written to DIR by the worker
    assert {"metrics.json", "run.log", "map.npz", "report.html"} <= set(rec["files"])
    assert json.loads(rec["files"]["metrics.json"])["interrupted_by"] == "timeout"
    written = batch._record(out, spec, batch.TaskOutcome(0, value=rec))
    assert written["status"] == "timeout"
    folder = out / spec.folder
    assert json.loads((folder / "metrics.json").read_text())["seed"] == 3
    assert json.loads((folder / batch.RUN_RECORD).read_text())["direct"] is False
    assert (folder / "map.npz").read_bytes() == rec["files"]["map.npz"]


@pytest.mark.timeout(600)
def test_a_team_run_in_a_batch_writes_the_team_s_metrics(tmp_path):
    """--robots 2 (run in-process here): the team's metrics.json (team, robots, link) and each
    robot's files; the summary flattens the team's figures (team.coverage ...)."""
    plan = batch.plan_batch(["tiny"], [1], fidelities=["kinematic"], localizations=["truth"],
                            robots=[2])  # fmt: skip
    (spec,) = plan.runs
    assert spec.robots == 2 and "robots2" in spec.folder
    out, token = batch.prepare_out_dir(tmp_path / "driver")
    job = {"spec": dataclasses.asdict(spec), "scenario": plan.scenarios["tiny"],
           "out_root": str(out), "token": token, "timeout_s": None, "command": None}  # fmt: skip
    saved = dict(os.environ)
    try:
        rec = batch.execute_run(job)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    assert rec["status"] == "complete", rec.get("error")
    folder = out / spec.folder
    m = json.loads((folder / "metrics.json").read_text())
    assert set(m["robots"]) == {"robot", "robot2"} and m["seed"] == 1
    assert (folder / "robots" / "robot2" / "map.npz").exists()
    (row,) = batch.summary_rows(plan, out)
    assert row["status"] == "complete" and row["robots"] == 2
    assert row["metrics"]["team.coverage"] == m["team"]["coverage"]
    assert row["metrics"]["team.contacts"] == 0


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_localization_trials_on_ray_match_the_serial_ones(tmp_path):
    """`localization-trial --workers 2` gives byte-identical trajectories to the serial run."""
    args = ["localization-trial", "--trials", "2", "--trails", "1", "--scenario", "flat",
            "--trail-length", "0.3", "--trail-width", "0.2", "--json", "--quiet"]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parent.parent), os.environ.get("PYTHONPATH", "")]))  # fmt: skip
    outs = {}
    for name, extra in (("serial", []), ("ray", ["--workers", "2"])):
        r = subprocess.run([sys.executable, "-m", "hexdrake", *args, "--out",
                            str(tmp_path / name), *extra],
                           capture_output=True, text=True, timeout=1500, env=env)  # fmt: skip
        assert r.returncode == 0, r.stderr[-2000:]
        outs[name] = json.loads(r.stdout.strip().splitlines()[-1])
    assert outs["ray"] == outs["serial"]
    for k in (1, 2):
        for source in ("reference", "vo", "vo_fused", "tracking"):
            f = f"trial{k}_{source}.tum"
            assert (tmp_path / "ray" / f).read_bytes() == (tmp_path / "serial" / f).read_bytes()


@pytest.mark.slow  # about a minute: kept out of the default run's 5-minute share of this issue
@pytest.mark.timeout(300)
@pytest.mark.skipif(shutil.which("ray") is None, reason="no `ray` command")
def test_a_batch_joins_a_cluster_started_with_ray_start(tmp_path):
    """`ray start --head` (on loopback here) and `hexdrake batch --address HOST:PORT` from
    another process: the package goes in the job's runtime environment, Ray's token is used,
    and the workers (on this machine) write into DIR directly."""
    import signal
    import socket
    import time

    with socket.socket() as s:  # a free port for the head
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_USAGE_STATS_ENABLED="0")
    head = subprocess.Popen(
        [shutil.which("ray"), "start", "--head", "--node-ip-address", "127.0.0.1", "--port",
         str(port), "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats",
         "--block"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True,
    )  # fmt: skip
    try:
        root = Path(__file__).resolve().parent.parent
        denv = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root),
                                                             os.environ.get("PYTHONPATH", "")]))  # fmt: skip
        out = tmp_path / "joined"
        r = None
        for _ in range(3):  # the head may still be starting
            r = subprocess.run(
                [sys.executable, "-m", "hexdrake", "batch", "--scenarios", "tiny", "--seeds", "2",
                 "--fidelity", "kinematic", "--address", f"127.0.0.1:{port}", "--out", str(out),
                 "--json", "--quiet"],
                capture_output=True, text=True, timeout=240, env=denv,
            )  # fmt: skip
            if "cannot join" not in r.stderr:
                break
            time.sleep(5)
        assert r.returncode == 0, r.stderr[-3000:]
        js = json.loads(r.stdout.strip().splitlines()[-1])
        assert (js["runs"], js["completed"], js["failed"]) == (1, 1, 0)
        assert "written by the workers straight into --out" in r.stdout
        (rec,) = out.glob("runs/tiny/*/seed2/" + batch.RUN_RECORD)
        info = json.loads(rec.read_text())
        assert info["status"] == "complete" and info["direct"] is True
    finally:
        os.killpg(head.pid, signal.SIGTERM)  # the head's group: gcs_server, raylet, agents
        try:
            head.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait(10)
