"""A wheel built from the repository installs and runs on its own: the robot model and the built-in
scenarios are package data (hexdrake/models), so `hexdrake explore --scenario tiny` works from a
fresh virtual environment, outside the repository, without the editable install."""

import json
import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _build_wheel(tmp_path: Path) -> Path:
    """`pip wheel` of a copy of the sources (the build writes build/ and *.egg-info into its tree;
    the copy also shows the wheel needs nothing outside hexdrake/, pyproject.toml and README.md)."""
    pytest.importorskip("wheel", reason="building a wheel offline needs the `wheel` package")
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build")
    shutil.copytree(ROOT / "hexdrake", src / "hexdrake", ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    dist = tmp_path / "dist"
    # --no-build-isolation: build with this environment's setuptools instead of downloading one
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation"]
        + ["--no-index", "-q", "-w", str(dist)],
        check=True,
        timeout=120,
    )
    (wheel,) = dist.glob("hexdrake-*.whl")
    return wheel


def _fresh_venv(tmp_path: Path) -> Path:
    """A venv that sees this environment's packages (drake, numpy, ...) through a .pth line but not
    its editable hexdrake: a path added by a .pth is not scanned for .pth files, so the editable
    install's finder is never loaded and `import hexdrake` can only find the wheel."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    deps = [p for p in site.getsitepackages() + [site.getusersitepackages()] if Path(p).is_dir()]
    (Path(purelib) / "_test_environment.pth").write_text("\n".join(deps) + "\n")
    return venv


@pytest.mark.timeout(300)
def test_wheel_installs_and_runs_tiny_outside_the_repository(tmp_path):
    wheel = _build_wheel(tmp_path)
    names = zipfile.ZipFile(wheel).namelist()
    assert "hexdrake/models/hexapod.sdf" in names
    assert "hexdrake/models/scenarios/tiny.yaml" in names

    venv = _fresh_venv(tmp_path)
    python = venv / "bin" / "python"
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps"]
        + ["--no-index", "-q", str(wheel)],
        check=True,
        timeout=120,
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    where = subprocess.run(
        [str(python), "-c", "import hexdrake, hexdrake.models as m; print(hexdrake.__file__)"],
        cwd=elsewhere,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    assert Path(where).is_relative_to(venv), where

    out = elsewhere / "run"
    proc = subprocess.run(
        [str(venv / "bin" / "hexdrake"), "explore", "--scenario", "tiny"]
        + ["--fidelity", "kinematic", "--localization", "truth", "--time-limit", "3"]
        + ["--out", str(out), "--json", "--quiet"],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    assert metrics["scenario"] == "tiny"
    assert metrics["exploration_time_s"] == pytest.approx(3.0)
    assert metrics["coverage"] > 0.0
    assert (out / "metrics.json").is_file() and (out / "map.png").is_file()
