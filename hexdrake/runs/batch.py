"""Batch trials on Ray (`hexdrake batch`): the cross product of scenarios x seeds x localization
sources x fidelities (with --set overrides for all) run as one Ray task per run, each in a fresh
worker process (`max_calls=1`) limited to one thread (numba, BLAS, OpenMP, OpenCV).

The diagram is built inside the worker (Drake diagrams do not pickle); the worker runs
hexdrake.runs.exploration's ExplorationRun with the usual outputs and its Meshcat replay (bound to
127.0.0.1 on a free port) and returns plain data. Each run's folder is DIR/runs/<scenario>/
<settings>/seed<k>/; a folder holding a final metrics.json is skipped (resume). The worker writes
straight into DIR when it sees the driver's marker file there (same machine or a shared
filesystem), else it writes to a temporary folder and its files come back to the driver, which
writes them. Without an address Ray starts on this machine bound to loopback only, without the
dashboard; with one (`auto` or HOST:PORT) the batch joins that cluster and the hexdrake package
travels to the workers in Ray's runtime environment.
"""

import contextlib
import copy
import dataclasses
import hashlib
import json
import math
import os
import re
import secrets
import shutil
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from hexdrake.atomic import write_bytes, write_text
from hexdrake.scenarios import (
    SCENARIO_DIR,
    Scenario,
    ScenarioError,
    apply_seed,
    load_scenario_text,
)

MARKER = ".hexdrake-batch"  # the driver's token in DIR: a worker that reads it writes straight
RUN_RECORD = "batch_run.json"  # per run folder: how the batch saw the run (status, error, log)
RUN_LOG = "run.log"  # per run folder: the worker's stdout and stderr during the run
LOG_TAIL_LINES = 40
# One thread per worker: every library that would start a pool reads one of these at import.
THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
    "RAY_USAGE_STATS_ENABLED": "0",
}
FIDELITIES = ("dynamic", "kinematic")
LOCALIZATIONS = ("truth", "tracking", "vo", "vo_fused")
MAX_ROBOTS = 6  # a team of more needs robots: entries (multi.offsets gives 5 besides the first)
# A final metrics.json: the run ended on its own (a stage's error included: it would again).
NOT_FINAL = ("running", "interrupted")
HARD_TIMEOUT_GRACE_S = 120.0  # past --timeout-s plus this a task that did not stop is killed


class BatchError(ValueError):
    """A batch that cannot start: names the flag or value and what is expected."""


# -- the run set ----------------------------------------------------------------------------------
def parse_seeds(text: str) -> list[int]:
    """`1-10`, `13,21,34,55,89`, or both (`1-3,7`): the seeds in the order given, each once."""
    seeds: list[int] = []
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        m = re.fullmatch(r"(-?\d+)(?:\s*-\s*(-?\d+))?", part)
        if not m:
            raise BatchError(
                f"--seeds {text!r}: {part!r} is not a seed or a range; use e.g. 1-10 or 13,21,34"
            )
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise BatchError(f"--seeds {text!r}: the range {part!r} runs backwards")
        if hi - lo >= 100_000:
            raise BatchError(f"--seeds {text!r}: the range {part!r} has more than 100000 seeds")
        seeds += [s for s in range(lo, hi + 1) if s not in seeds]
    if not seeds:
        raise BatchError(f"--seeds {text!r}: no seed given; use e.g. 1-10 or 13,21,34")
    return seeds


def parse_list(flag: str, text: str, allowed: tuple[str, ...]) -> list[str]:
    vals = [v.strip() for v in str(text).split(",") if v.strip()]
    bad = [v for v in vals if v not in allowed]
    if bad or not vals:
        raise BatchError(
            f"{flag} {text!r}: {', '.join(bad) or 'nothing given'}; expected a comma-separated "
            f"list of {', '.join(allowed)}"
        )
    return list(dict.fromkeys(vals))


def parse_robots(text: str) -> list[int]:
    try:
        vals = [int(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise BatchError(f"--robots {text!r}: expected robot counts like 1 or 1,2") from None
    if not vals or min(vals) < 1:
        raise BatchError(f"--robots {text!r}: robot counts must be positive integers")
    if max(vals) > MAX_ROBOTS:
        raise BatchError(f"--robots {text!r}: at most {MAX_ROBOTS} robots per run")
    return list(dict.fromkeys(vals))


def parse_sets(items: list[str] | None) -> dict[str, object]:
    """`--set key=value` pairs: dotted scenario keys, values read as YAML scalars or lists
    (`0.1`, `false`, `[1.0, 1.0, 0.0]`)."""
    import yaml

    out: dict[str, object] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*", key):
            raise BatchError(
                f"--set {item!r}: expected key=value with a dotted scenario key, e.g. "
                "mapping.resolution=0.1"
            )
        try:
            out[key] = yaml.safe_load(value) if value.strip() else ""
        except yaml.YAMLError as e:
            raise BatchError(f"--set {item!r}: the value is not valid YAML ({e})") from None
    return out


def _nested(key: str, value) -> dict:
    d: dict = {}
    node = d
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return d


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def scenario_file(name_or_path: str) -> Path:
    """The YAML file of a scenario argument, by hexdrake.scenarios.load_scenario's rule (a bare
    name is a built-in scenario unless such a file exists)."""
    path = Path(name_or_path)
    if not path.suffix and not path.is_file():
        builtin = sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ScenarioError(
                f"no scenario named '{name_or_path}'; built in: {', '.join(builtin)}"
            )
    if not path.is_file():
        raise ScenarioError(f"scenario file not found: {path}")
    return path


def load_with_overrides(name_or_path: str, overrides: dict[str, object]) -> Scenario:
    """The scenario with every --set key applied. Each key is first checked against the schema
    on its own (an unknown key or a wrong type names `--set KEY=...`), then the whole scenario
    with all of them (checks across keys name the file)."""
    import yaml

    path = scenario_file(name_or_path)
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{path}: cannot be read as a YAML text file ({e})") from None
    base_dir = str(path.resolve().parent)
    if not overrides:
        return load_scenario_text(text, source=str(path), base_dir=base_dir)
    for key, value in overrides.items():
        alone = yaml.safe_dump(_nested(key, value))
        load_scenario_text(alone, source=f"--set {key}={value!r}", base_dir=base_dir)
    data = yaml.safe_load(text)
    if not isinstance(data, dict):
        data = {}
    for key, value in overrides.items():
        data = _merge(data, _nested(key, value))
    return load_scenario_text(
        yaml.safe_dump(data, sort_keys=False), source=f"{path} with --set", base_dir=base_dir
    )


def settings_slug(settings: dict, defaults: dict) -> str:
    """A folder name for a run's settings: the non-default ones, readable (`kinematic`,
    `vo`, `mapping.resolution-0.1`), then a short hash of all of them."""
    parts = []
    for k, v in settings.items():
        if k in defaults and defaults[k] == v:
            continue
        if k in ("fidelity", "localization"):
            parts.append(str(v))
        elif k == "robots":
            parts.append(f"robots{v}")
        elif isinstance(v, list):
            parts.append(f"{k}-{'-'.join(str(x) for x in v)}")
        else:
            parts.append(f"{k}-{v if isinstance(v, str) else json.dumps(v)}")
    readable = re.sub(r"[^A-Za-z0-9._-]+", "-", "_".join(parts))
    readable = re.sub(r"-{2,}", "-", readable).strip("-") or "default"
    digest = hashlib.sha1(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:8]
    return f"{readable[:80]}_{digest}"


@dataclass
class RunSpec:
    scenario: str  # the scenario's label: a built-in name or the YAML file's stem
    seed: int
    fidelity: str
    localization: str
    robots: int
    settings: dict  # every setting of the run (fidelity, localization, robots, --set keys)
    slug: str
    folder: str  # relative to DIR: runs/<scenario>/<slug>/seed<k>


@dataclass
class BatchPlan:
    runs: list[RunSpec]
    scenarios: dict[str, Scenario]  # label -> the scenario with --set applied
    setting_names: list[str]
    overrides: dict = field(default_factory=dict)


def plan_batch(
    scenarios: list[str],
    seeds: list[int],
    *,
    localizations: list[str] | None = None,
    fidelities: list[str] | None = None,
    robots: list[int] | None = None,
    overrides: dict | None = None,
) -> BatchPlan:
    """Loads and checks every scenario with the overrides and lays out the run set; raises
    ScenarioError or BatchError (naming the scenario, key or value) before anything runs."""
    overrides = overrides or {}
    robots = robots or [1]
    loaded: dict[str, Scenario] = {}
    for name in scenarios:
        label = Path(name).stem if Path(name).suffix else name
        if label in loaded:
            raise BatchError(f"--scenarios: two scenarios are named {label!r}")
        loaded[label] = load_with_overrides(name, overrides)
    names = ["fidelity", "localization", "robots", *overrides]
    runs = []
    for label, s in loaded.items():
        defaults = {
            "fidelity": s.simulation.fidelity,
            "localization": s.localization.source,
            "robots": 1,
        }
        for fid in fidelities or [s.simulation.fidelity]:
            for loc in localizations or [s.localization.source]:
                if fid == "kinematic" and loc == "vo_fused":
                    raise BatchError(
                        "--localization vo_fused needs the IMU of the dynamic simulation; "
                        "not with --fidelity kinematic"
                    )
                for n in robots:
                    if n > 1:  # what a team cannot be yet, refused before anything starts
                        from hexdrake.diagrams.team import check_team_scenario

                        try:
                            check_team_scenario(s, n, fid, loc)
                        except ValueError as e:
                            raise BatchError(f"--robots {n}: {label}: {e}") from None
                    settings = {"fidelity": fid, "localization": loc, "robots": n, **overrides}
                    slug = settings_slug(settings, defaults)
                    for seed in seeds:
                        folder = f"runs/{_safe(label)}/{slug}/seed{seed}"
                        runs.append(RunSpec(label, seed, fid, loc, n, settings, slug, folder))
    return BatchPlan(runs, loaded, names, dict(overrides))


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", name)


def final_metrics(folder: Path) -> dict | None:
    """The folder's metrics.json when it is final (the run ended on its own), else None."""
    p = Path(folder) / "metrics.json"
    try:
        m = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return m if isinstance(m, dict) and m.get("status") not in NOT_FINAL else None


# -- the worker -----------------------------------------------------------------------------------
def _log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-lines:])


@contextlib.contextmanager
def _output_to(path: Path):
    """While inside, this process's stdout and stderr (the file descriptors: Drake's C++ logs
    too) go to `path`."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(path, "ab", buffering=0) as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def _one_thread() -> None:
    for k, v in THREAD_ENV.items():
        os.environ.setdefault(k, v)
    with contextlib.suppress(Exception):
        import cv2

        cv2.setNumThreads(1)


def execute_run(job: dict, heightfield: bytes | None = None) -> dict:
    """One run of a batch (the body of its Ray task; also callable in-process): builds the
    diagram, runs it, writes its outputs and returns a plain-data record: status, error, log
    tail, start and end times, the metrics, and the files when they are not written to DIR
    directly. Never raises for a failed run: the failure is the record."""
    started = time.time()
    _one_thread()
    spec = RunSpec(**job["spec"])
    out_root = Path(job["out_root"])
    marker = out_root / MARKER
    direct = False
    with contextlib.suppress(OSError):
        direct = marker.read_text().strip() == job["token"]
    tmp = None
    if direct:
        out = out_root / spec.folder
    else:
        tmp = Path(tempfile.mkdtemp(prefix="hexdrake-batch-"))
        out = tmp / "run"
    out.mkdir(parents=True, exist_ok=True)
    from hexdrake.runs.outputs import remove_previous_run

    remove_previous_run(out)  # a previous attempt's checkpoint: the folder never mixes two runs
    log_path = out / RUN_LOG
    log_path.unlink(missing_ok=True)
    record = {
        "folder": spec.folder,
        "status": "error",
        "error": None,
        "started": started,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "direct": direct,
    }
    try:
        with _output_to(log_path):
            print(f"hexdrake batch: {spec.folder} on {record['host']} (pid {os.getpid()})")
            metrics = _run_exploration(job, spec, out, heightfield, started)
        record["metrics"] = metrics
        status = metrics["status"]
        if status == "interrupted" and metrics.get("interrupted_by") == "timeout":
            status = "timeout"
            record["error"] = (
                f"passed --timeout-s {job['timeout_s']:g} s of wall time at "
                f"t = {metrics['exploration_time_s']} s simulated"
            )
        elif status == "error":
            record["error"] = metrics.get("error")
        record["status"] = status
    except BaseException as e:  # a failure before or around the run: the record says so
        record["error"] = f"{type(e).__name__}: {e}"
        record["traceback"] = "".join(traceback.format_exception(type(e), e, e.__traceback__))
        with contextlib.suppress(OSError), open(log_path, "a") as f:
            f.write(record["traceback"])
    record["log_tail"] = _log_tail(log_path)
    record["ended"] = time.time()
    import resource

    usage = resource.getrusage(resource.RUSAGE_SELF)  # the run's process (max_calls=1)
    record["max_rss_mb"] = round(usage.ru_maxrss / 1024, 1)
    record["cpu_time_s"] = round(usage.ru_utime + usage.ru_stime, 2)
    if tmp is not None:
        record["files"] = {
            str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()
        }
        shutil.rmtree(tmp, ignore_errors=True)
    return record


def _run_team(job, spec: RunSpec, scenario, out: Path, started: float) -> dict:
    """A run of spec.robots robots (issue 14: hexdrake.runs.team, either fidelity): the team's
    metrics.json (`team`, `robots`, `link`: the summary flattens them, `team.coverage` ...) and
    outputs, no replay, no checkpoints."""
    from hexdrake.diagrams.team import build_team_diagram
    from hexdrake.runs.exploration import RunOptions
    from hexdrake.runs.team import TeamRun, write_team_outputs

    td = build_team_diagram(scenario, spec.robots, source=spec.localization,
                            fidelity=spec.fidelity)  # fmt: skip
    run = TeamRun(td, RunOptions(catch_signals=False))
    result = _run_with_timeout(job, started, run.stop.request, run.run)
    m = result.metrics
    m["seed"] = spec.seed
    write_team_outputs(run, result, out)
    print(f"hexdrake batch: {spec.folder}: {m['status']} at t = {m['exploration_time_s']} s")
    return m


def _run_exploration(job, spec: RunSpec, out: Path, heightfield, started: float) -> dict:
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.localization.metrics import MetricsParams, evaluate
    from hexdrake.localization.trajectory import Trajectory
    from hexdrake.runs.exploration import ExplorationRun, RunOptions, write_outputs
    from hexdrake.runs.meshcat import open_meshcat
    from hexdrake.runs.replay import replay_html, start_replay

    scenario = copy.deepcopy(job["scenario"])
    if heightfield is not None:  # the driver's heightfield file, for a worker on another machine
        hf = Path(tempfile.mkdtemp(prefix="hexdrake-batch-terrain-")) / "heightfield.npy"
        write_bytes(hf, heightfield)
        scenario.terrain = dataclasses.replace(scenario.terrain, heightfield=str(hf))
    apply_seed(scenario, spec.seed)
    if spec.robots > 1:
        scenario.multi.link.seed = spec.seed
        return _run_team(job, spec, scenario, out, started)
    meshcat = open_meshcat(show=False)  # for the replay only: 127.0.0.1, a free port
    exp = build_exploration_diagram(
        scenario, meshcat=meshcat, source=spec.localization, fidelity=spec.fidelity
    )
    options = RunOptions(
        out_dir=str(out), checkpoint_s=job.get("checkpoint_s", 60.0), catch_signals=False,
        command=job.get("command"),
    )  # fmt: skip
    run = ExplorationRun(exp, options)
    result = _run_with_timeout(
        job, started, run.request_stop, run.run, before=lambda: start_replay(run)
    )
    m = result.metrics
    m["seed"] = spec.seed
    t, p, q = result.true_trajectory
    te, pe, qe = result.est_trajectory
    if len(t) and len(te):  # the estimate's error in the world frame (no alignment)
        ate = evaluate(Trajectory(t, p, q), Trajectory(te, pe, qe), MetricsParams(align="none"))
        m["ate_t_mean_m"] = _finite(ate["ate_t_mean"])
        m["ate_t_rmse_m"] = _finite(ate["ate_t_rmse"])
    replay = replay_html(run, m["status"])
    write_outputs(run, result, out)
    if replay is not None:
        write_text(out / "replay.html", replay)
    print(f"hexdrake batch: {spec.folder}: {m['status']} at t = {m['exploration_time_s']} s")
    return m


def _run_with_timeout(job, started: float, request_stop, run, before=None):
    """run() with the job's timeout_s (from `started`, wall clock): a timer asks the run to stop
    (reason "timeout": it ends interrupted, its outputs kept); before() runs once the timer is
    set, ahead of the run."""
    timer = None
    if job.get("timeout_s"):
        left = job["timeout_s"] - (time.time() - started)
        timer = threading.Timer(max(0.0, left), request_stop, ("timeout",))
        timer.daemon = True
        timer.start()
    if before is not None:
        before()
    try:
        return run()
    finally:
        if timer is not None:
            timer.cancel()


def _finite(x):
    return round(float(x), 5) if x is not None and math.isfinite(x) else None


# -- Ray ------------------------------------------------------------------------------------------
def _ray():
    try:
        import ray
    except ModuleNotFoundError:
        raise BatchError(
            "hexdrake batch needs Ray: pip install 'hexdrake[batch]' (or pip install ray)"
        ) from None
    return ray


_SAVED_SIGNALS: dict = {}  # the handlers ray.init replaced, put back by shutdown_ray


def shutdown_ray() -> None:
    """ray.shutdown(), and the SIGINT / SIGTERM handlers this process had before connect_ray
    put back (ray.init installs its own and leaves them: a later Ctrl-C or SIGTERM in the same
    process would go to Ray's)."""
    import signal

    _ray().shutdown()
    for sig, handler in _SAVED_SIGNALS.items():
        with contextlib.suppress(ValueError, TypeError):  # not the main thread / not Python's
            signal.signal(sig, handler)
    _SAVED_SIGNALS.clear()


def connect_ray(address: str | None, workers: int | None) -> bool:
    """Connects this process to Ray: an existing connection is kept; without an address a
    local Ray starts with `workers` CPUs, bound to 127.0.0.1 only (no dashboard, no usage
    stats); with one (`auto`, HOST:PORT) the batch joins that cluster. True when this call
    started the connection (the caller shuts it down)."""
    ray = _ray()
    if ray.is_initialized():
        return False
    import logging
    import signal

    _SAVED_SIGNALS.clear()
    _SAVED_SIGNALS.update({s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)})

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address is None or _is_loopback(address):
        # Ray binds its servers to the node's address, and takes the machine's outward address
        # for it even when told 127.0.0.1 (a driver too, for the address it joins), unless
        # clusters are off (its macOS/Windows mode): then everything stays on loopback.
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
        from ray._private import ray_constants

        ray_constants.ENABLE_RAY_CLUSTER = False
    if address is None:
        ray.init(
            address="local",  # a new instance, even when a `ray start` cluster runs here
            num_cpus=workers or os.cpu_count() or 1,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.ERROR,
            object_store_memory=256 * 1024 * 1024,
            runtime_env=runtime_env(remote=False),
        )
        return True
    with contextlib.suppress(ImportError, AttributeError):  # Ray 2.60's token authentication
        # the token of ~/.ray/auth_token (or RAY_AUTH_TOKEN), as `ray start` uses it
        from ray._private.authentication import authentication_token_setup as auth

        auth.maybe_enable_token_auth_if_token_available(warn_if_disabled=False)
    try:
        ray.init(
            address=address,
            log_to_driver=False,
            logging_level=logging.ERROR,
            runtime_env=runtime_env(remote=True),  # the package travels to the workers
        )
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise BatchError(
            f"--address {address}: cannot join a Ray cluster there ({str(e).strip()[:300]}); "
            "start one with `ray start --head` (docs/batch.md)"
        ) from None
    return True


def _is_loopback(address: str) -> bool:
    host = address.rsplit(":", 1)[0].strip("[]") if ":" in address else address
    return host in ("localhost", "::1") or host.startswith("127.")


def local_node_ips() -> list[str]:
    """The node addresses of the connected Ray cluster (a test checks loopback)."""
    return sorted({n["NodeManagerAddress"] for n in _ray().nodes() if n.get("Alive")})


def runtime_env(remote: bool) -> dict:
    """The job's runtime environment: one thread per worker, and on a cluster the hexdrake
    package (Ray uploads it once; a task-level environment cannot carry a folder)."""
    env: dict = {"env_vars": dict(THREAD_ENV)}
    if remote:
        import hexdrake

        env["py_modules"] = [str(Path(hexdrake.__file__).resolve().parent)]
    return env


@dataclass
class TaskOutcome:
    index: int
    value: object = None  # what the task returned
    error: str | None = None  # the task could not finish: killed, crashed, timed out
    status: str | None = None  # timeout | crashed | interrupted when error is set
    submitted: float = 0.0
    ended: float = 0.0


def run_tasks(
    fn: Callable,
    args: list[tuple],
    *,
    capacity: int,
    hard_timeout_s: float | None = None,
    on_done: Callable[[TaskOutcome], None] | None = None,
    progress: Callable[[dict], None] | None = None,
) -> list[TaskOutcome]:
    """Runs fn(*args[i]) as one Ray task each (one CPU, a fresh process: max_calls=1, no
    retries), at most `capacity` at a time; a task running past hard_timeout_s is killed.
    on_done is called as each one ends; progress with {running, done, pending} now and then.
    Ctrl-C cancels the tasks in flight and raises KeyboardInterrupt."""
    ray = _ray()
    task = ray.remote(num_cpus=1, max_calls=1, max_retries=0)(fn)
    job_env = ray.get_runtime_context().runtime_env or {}
    if not job_env.get("env_vars"):  # a Ray this process did not connect: one thread per task
        task = task.options(runtime_env={"env_vars": dict(THREAD_ENV)})
    todo = list(range(len(args)))[::-1]
    inflight: dict = {}  # ObjectRef -> (index, submitted)
    outcomes: list[TaskOutcome] = []
    try:
        while todo or inflight:
            while todo and len(inflight) < capacity:
                i = todo.pop()
                inflight[task.remote(*args[i])] = (i, time.time())
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=0.5)
            now = time.time()
            ended = list(ready)
            if hard_timeout_s:
                for ref, (_i, t0) in inflight.items():
                    if ref not in ready and now - t0 > hard_timeout_s:
                        ray.cancel(ref, force=True)
                        ended.append(ref)
            for ref in ended:
                i, t0 = inflight.pop(ref)
                o = TaskOutcome(i, submitted=t0)
                try:
                    o.value = ray.get(ref, timeout=30)
                except ray.exceptions.TaskCancelledError:
                    o.error = f"killed after {hard_timeout_s:g} s of wall time (it did not stop)"
                    o.status = "timeout"
                except (ray.exceptions.RayError, Exception) as e:  # the worker died
                    o.error = f"{type(e).__name__}: {str(e).strip().splitlines()[0][:300]}"
                    o.status = "timeout" if ref not in ready else "crashed"
                o.ended = time.time()
                outcomes.append(o)
                if on_done is not None:
                    on_done(o)
            if progress is not None:
                progress({"running": len(inflight), "done": len(outcomes), "pending": len(todo)})
    except KeyboardInterrupt:
        for ref in inflight:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise
    return outcomes


# -- the batch ------------------------------------------------------------------------------------
@dataclass
class BatchResult:
    runs: int
    completed: int  # finished in this invocation
    failed: int  # failed in this invocation
    skipped: int  # finished before
    wall_time_s: float
    runs_wall_time_s: float
    summary_csv: str
    report_html: str
    summary_json: str = ""
    direct_writes: int = 0  # runs whose worker wrote straight into DIR
    shipped: int = 0  # runs whose files came back to the driver

    def json(self) -> dict:
        keys = ("runs", "completed", "failed", "skipped", "wall_time_s", "runs_wall_time_s",
                "summary_csv", "report_html")  # fmt: skip
        return {k: getattr(self, k) for k in keys}


def prepare_out_dir(out) -> tuple[Path, str]:
    """Creates DIR and writes the marker a worker on a shared filesystem recognizes."""
    from hexdrake.runs.outputs import OutputDirError

    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise OutputDirError(f"--out {out}: is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        token = secrets.token_hex(16)
        write_text(out / MARKER, token + "\n")
    except OSError as e:
        raise OutputDirError(f"--out {out}: cannot write there ({e.strerror})") from None
    return out, token


def run_batch(
    plan: BatchPlan,
    out_dir,
    *,
    workers: int | None = None,
    address: str | None = None,
    timeout_s: float | None = None,
    progress: Callable[[dict], None] | None = None,
    command: list[str] | None = None,
    wall0: float | None = None,
) -> BatchResult:
    """Runs the plan's runs that are not final yet on Ray and writes DIR's summaries."""
    wall0 = time.perf_counter() if wall0 is None else wall0
    out, token = prepare_out_dir(out_dir)
    todo = [r for r in plan.runs if final_metrics(out / r.folder) is None]
    skipped = len(plan.runs) - len(todo)
    counts = {"completed": 0, "failed": 0, "direct": 0, "shipped": 0}
    spans: list[tuple[float, float]] = []
    started = time.time()
    state = {"running": 0}

    def report(now: dict | None = None) -> None:
        state.update(now or {})
        if progress is not None:
            progress({"total": len(plan.runs), "skipped": skipped, "todo": len(todo),
                      "completed": counts["completed"], "failed": counts["failed"],
                      "running": state["running"], "elapsed_s": time.time() - started})  # fmt: skip

    if todo:
        owned = connect_ray(address, workers)
        try:
            remote = address is not None
            ray = _ray()
            capacity = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
            blobs = {}
            args = []
            for r in todo:
                s = plan.scenarios[r.scenario]
                hf = _heightfield_ref(s, blobs) if remote else None
                job = {"spec": dataclasses.asdict(r), "scenario": s, "out_root": str(out),
                       "token": token, "timeout_s": timeout_s, "command": command}  # fmt: skip
                args.append((job, hf))
            hard = timeout_s + max(HARD_TIMEOUT_GRACE_S, 0.25 * timeout_s) if timeout_s else None

            def done(o: TaskOutcome) -> None:
                spec = todo[o.index]
                rec = _record(out, spec, o)
                if rec["status"] in _failed():
                    counts["failed"] += 1
                else:
                    counts["completed"] += 1
                if rec.get("direct") is not None:  # a task that returned: where its files went
                    counts["direct" if rec["direct"] else "shipped"] += 1
                spans.append((rec.get("started") or o.submitted, rec.get("ended") or o.ended))
                report()

            try:
                run_tasks(execute_run, args, capacity=capacity, hard_timeout_s=hard,
                          on_done=done, progress=report)  # fmt: skip
            except KeyboardInterrupt:  # the summaries of what is done, then the interruption
                write_summaries(plan, out, command=command)
                raise
        finally:
            if owned:
                shutdown_ray()
    paths = write_summaries(plan, out, command=command)
    wall = time.perf_counter() - wall0
    # the workers stamp their runs with the wall clock (time.time: they may be other hosts),
    # the command times itself on its monotonic clock: a step of the wall clock while the
    # batch runs (a VM paused and set right after) can put the runs' span past the command's
    # own time (measured: 112.7 against 93.6 s), which it cannot be
    span = max(e for _, e in spans) - min(s for s, _ in spans) if spans else 0.0
    return BatchResult(
        runs=len(plan.runs),
        completed=counts["completed"],
        failed=counts["failed"],
        skipped=skipped,
        wall_time_s=round(wall, 2),
        runs_wall_time_s=round(min(span, wall), 2),
        summary_csv=str(paths["summary_csv"]),
        report_html=str(paths["report_html"]),
        summary_json=str(paths["summary_json"]),
        direct_writes=counts["direct"],
        shipped=counts["shipped"],
    )


def _failed():
    from hexdrake.evaluation.batch_summary import FAILED_STATUSES

    return FAILED_STATUSES


def _heightfield_ref(s: Scenario, blobs: dict):
    """The scenario's heightfield file as a Ray object (put once per file), for workers on
    other machines; None for a generated terrain."""
    if not s.terrain.heightfield:
        return None
    p = Path(s.terrain.heightfield)
    p = (p if p.is_absolute() else Path(s.base_dir or ".") / p).resolve()
    if p not in blobs:
        blobs[p] = _ray().put(p.read_bytes())
    return blobs[p]


def _record(out: Path, spec: RunSpec, o: TaskOutcome) -> dict:
    """Writes what came back from one task into its folder (its files when they were shipped,
    and batch_run.json); returns the record."""
    folder = out / spec.folder
    folder.mkdir(parents=True, exist_ok=True)
    if o.value is not None:
        rec = dict(o.value)
        files = rec.pop("files", None)
        if files:
            # metrics.json last, as the run itself writes it: a final one only beside its files
            for name in sorted(files, key=lambda n: n == "metrics.json"):
                dest = folder / name
                dest.parent.mkdir(parents=True, exist_ok=True)
                write_bytes(dest, files[name])
    else:  # the task never returned: killed or crashed
        rec = {"folder": spec.folder, "status": o.status, "error": o.error,
               "started": o.submitted, "ended": o.ended,
               "log_tail": _log_tail(folder / RUN_LOG)}  # fmt: skip
    rec.pop("metrics", None)
    keys = ("status", "error", "log_tail", "host", "pid", "direct", "max_rss_mb", "cpu_time_s")
    info = {k: rec.get(k) for k in keys}
    info |= {"seed": spec.seed, "scenario": spec.scenario, "settings": spec.settings}
    info["wall_time_s"] = round((rec.get("ended") or 0) - (rec.get("started") or 0), 2)
    if rec.get("traceback"):
        info["traceback"] = rec["traceback"]
    write_text(folder / RUN_RECORD, json.dumps(info, indent=2) + "\n")
    rec["status"] = info["status"]
    return rec


def summary_rows(plan: BatchPlan, out: Path) -> list[dict]:
    """One row per run of the plan, from its folder: the final metrics.json, or batch_run.json
    for a run that failed without one, or status `not_run`."""
    from hexdrake.evaluation.batch_summary import numeric_metrics

    rows = []
    for r in plan.runs:
        folder = out / r.folder
        m = final_metrics(folder)
        rec = {}
        with contextlib.suppress(OSError, json.JSONDecodeError):
            rec = json.loads((folder / RUN_RECORD).read_text())
        if m is not None:
            status, error = m["status"], m.get("error")
        elif rec:
            status, error = rec.get("status") or "error", rec.get("error")
        else:
            status, error = "not_run", None
        metrics = {k: v for k, v in numeric_metrics(m or {}).items() if k != "seed"}
        row = {"scenario": r.scenario, "settings": r.slug, "seed": r.seed, "status": status,
               "folder": r.folder, "error": error, "metrics": metrics,
               "log_tail": rec.get("log_tail") if status != "complete" else None}  # fmt: skip
        row |= {k: r.settings.get(k) for k in plan.setting_names}
        rows.append(row)
    return rows


def write_summaries(plan: BatchPlan, out: Path, command: list[str] | None = None) -> dict:
    """DIR/summary.csv, DIR/summary.json and DIR/report.html from the run folders."""
    from hexdrake.evaluation.batch_report import write_batch_report
    from hexdrake.evaluation.batch_summary import csv_text, group_summary

    rows = summary_rows(plan, out)
    groups = group_summary(rows, plan.setting_names)
    csv_path = write_text(out / "summary.csv", csv_text(rows, plan.setting_names))
    summary = {
        "runs": len(rows),
        "statuses": _count(r["status"] for r in rows),
        "settings": plan.setting_names,
        "groups": groups,
    }
    json_path = write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    html_path = write_batch_report(out, rows, groups, plan.setting_names, command=command)
    return {"summary_csv": csv_path, "summary_json": json_path, "report_html": html_path}


def _count(items) -> dict:
    out: dict = {}
    for x in items:
        out[x] = out.get(x, 0) + 1
    return out


# -- localization trials --------------------------------------------------------------------------
def execute_trial(scenario: Scenario, n_trails: int, trail) -> object:
    """One localization trial (hexdrake.runs.localization_trial) in a Ray worker with one
    thread; returns its TrialRun (trajectories as arrays: plain data)."""
    _one_thread()
    from hexdrake.runs.localization_trial import run_localization_trial

    return run_localization_trial(scenario, n_trails, trail)


def run_trials_on_ray(
    jobs: list[tuple], *, workers: int | None = None, address: str | None = None, progress=None
) -> list:
    """execute_trial(*job) for every job, as one Ray task each (at most `workers` at a time);
    the TrialRuns in the jobs' order. A trial that fails raises BatchError naming it."""
    owned = connect_ray(address, workers)
    try:
        ray = _ray()
        capacity = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        outcomes = run_tasks(execute_trial, jobs, capacity=capacity, progress=progress)
    finally:
        if owned:
            shutdown_ray()
    outcomes.sort(key=lambda o: o.index)
    for o in outcomes:
        if o.error is not None:
            raise BatchError(f"trial {o.index + 1} failed: {o.error}")
    return [o.value for o in outcomes]
