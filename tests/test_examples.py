"""Smoke tests: every example script runs to the end with short settings."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize(
    "script, args, expect",
    [
        ("walk.py", ["--duration", "1.0"], "after 1.0 s"),
        ("explore.py", ["--time-limit", "5", "--no-meshcat"], "t="),
        ("custom_stage.py", ["--time-limit", "10"], "coverage"),
        ("map_from_clouds.py", ["--out", "{tmp}"], "cells per class"),
    ],
)
@pytest.mark.timeout(900)
def test_example_runs(script, args, expect, tmp_path):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert expect in r.stdout
