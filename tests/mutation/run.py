"""Offline mutation testing of the modules that hold the thesis's formulas (docs/testing.md).

cosmic-ray's local distributor mutates the module on disk, so this never runs in the work tree:
it copies the tracked files into a scratch directory and runs there, one mutant at a time, at
`nice -n 15`. A dev tool, not in CI: `pip install cosmic-ray` (or the `mutation` extra), then

    python tests/mutation/run.py --scratch /tmp/hexdrake-mutation            # every module
    python tests/mutation/run.py --scratch /tmp/hexdrake-mutation kalman     # one
    python tests/mutation/run.py --scratch /tmp/hexdrake-mutation --rerun-survivors

Which mutants run (the rest are recorded as skipped): one meaningful replacement per operator
site (+ -> -, * -> /, < -> <=, == -> !=, ...; not the ten bitwise and shift swaps of every
arithmetic operator, which a float crashes on), one NumberReplacer mutant per literal (n + 1),
and only the functions with formulas in them (no constructors, dataclass bodies or accessors).
"""

import argparse
import os
import re
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PYTEST = "python -m pytest -x -q -p no:cacheprovider -p no:hypothesispytest -p no:benchmark"

# module -> its own fast tests
MODULES = {
    "mapping_fusion": ("hexdrake/mapping/fusion.py", "tests/test_mapping_fusion.py"),
    "traversability": ("hexdrake/mapping/traversability.py", "tests/test_mapping_grid.py"),
    "frontiers": ("hexdrake/mapping/frontiers.py", "tests/test_mapping_grid.py"),
    "follower": ("hexdrake/planning/follower.py", "tests/test_planning.py -k follower"),
    "goals": ("hexdrake/planning/goals.py", "tests/test_planning.py -k 'select_goal or blacklist'"),
    "pose_fusion": ("hexdrake/localization/fusion.py", "tests/test_kalman.py -k fusion"),
    "kalman": ("hexdrake/localization/kalman.py", "tests/test_kalman.py"),
    "quaternion": ("hexdrake/localization/quaternion.py", "tests/test_localization_quaternion.py"),
    # the tracked robot's fusion (issue 12): its fast tests (not the 16 s tilt run or the
    # 4 s drive through the system)
    "tracked_fusion": (
        "hexdrake/localization/tracked_fusion.py",
        "tests/test_lidar_odometry.py -k '(fused or fusion or scale or gravity or turn or "
        "kinematic_imu) and not wandering and not drifts_by'",
    ),
    # the team's coordinated goals and yielding (issue 14)
    "coordination": ("hexdrake/team/coordination.py", "tests/test_team.py"),
}

KEEP = [
    r"core/ReplaceBinaryOperator_(Add_Sub|Sub_Add|Mul_Div|Div_Mul|Pow_Mul|FloorDiv_Div"
    r"|Mod_FloorDiv|BitAnd_BitOr|BitOr_BitAnd|MatMult_Mul)$",
    r"core/ReplaceComparisonOperator_(Lt_LtE|LtE_Lt|Gt_GtE|GtE_Gt|Eq_NotEq|NotEq_Eq|Is_IsNot"
    r"|IsNot_Is|In_NotIn|NotIn_In)$",
    r"core/NumberReplacer$",
    r"core/ReplaceUnaryOperator_(USub_UAdd|Delete_Not)$",
    r"core/(AddNot|ReplaceAndWithOr|ReplaceOrWithAnd|ReplaceTrueWithFalse|ReplaceFalseWithTrue"
    r"|ZeroIterationForLoop|ReplaceBreakWithContinue|ReplaceContinueWithBreak)$",
]
# constructors, dataclass bodies, accessors and argument checks: no formula in them
SKIP_DEFS = {None, "__init__", "_as_quat", "GateResult", "GoalChoice", "BlacklistEntry",
             "Blacklist", "PathFollower", "set_path", "set_command", "p", "dr", "done",
             "from_params", "update"}  # fmt: skip


def keep(operator: str, occurrence: int, definition: str | None) -> bool:
    if definition in SKIP_DEFS:
        return False
    if operator == "core/NumberReplacer" and occurrence % 2:
        return False  # NumberReplacer makes n + 1 and n - 1 of every literal: one is enough
    return any(re.match(k, operator) for k in KEEP)


def copy_tree(scratch: Path) -> None:
    """The work tree's files (uncommitted and untracked ones included, ignored ones not)."""
    ls = ["git", "ls-files", "--cached", "--others", "--exclude-standard"]
    files = subprocess.run(ls, cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        src, dst = ROOT / f, scratch / f
        if src.is_file():
            dst.parent.mkdir(parents=True, exist_ok=True)
            if not dst.exists() or dst.read_bytes() != src.read_bytes():
                shutil.copy2(src, dst)


def mark_skipped(db: Path) -> tuple[int, int]:
    """Record the mutants keep() rejects as SKIPPED (cosmic-ray's own filters do the same)."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    n_run = n_skip = 0
    with use_db(str(db), WorkDB.Mode.open) as work_db:
        for item in list(work_db.pending_work_items):
            m = item.mutations[0]
            if keep(m.operator_name, m.occurrence, m.definition_name):
                n_run += 1
            else:
                work_db.set_result(item.job_id, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
                n_skip += 1
    return n_run, n_skip


def summary(db: Path) -> dict:
    con = sqlite3.connect(db)
    out = {"killed": 0, "timeout": 0, "survived": 0, "other": 0}
    for worker, test, output in con.execute(
        "SELECT worker_outcome, test_outcome, output FROM work_results"
    ):
        if worker == "SKIPPED":
            continue
        if worker == "NORMAL" and test == "KILLED":
            out["timeout" if output == "timeout" else "killed"] += 1
        elif worker == "NORMAL" and test == "SURVIVED":
            out["survived"] += 1
        else:
            out["other"] += 1
    ran = out["killed"] + out["timeout"] + out["survived"]
    out["score"] = round((out["killed"] + out["timeout"]) / ran, 3) if ran else None
    out["survivors"] = [
        (row, d, op)
        for row, d, op in con.execute(
            "SELECT m.start_pos_row, m.definition_name, m.operator_name FROM mutation_specs m"
            " JOIN work_results r ON r.job_id = m.job_id WHERE r.test_outcome = 'SURVIVED'"
            " ORDER BY m.start_pos_row"
        )
    ]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*", help=f"any of {', '.join(MODULES)} (default: all)")
    ap.add_argument("--scratch", type=Path, required=True, help="copy to mutate (not the repo)")
    ap.add_argument("--timeout", type=float, default=30.0, help="s per mutant (a hang: killed)")
    ap.add_argument("--rerun-survivors", action="store_true", help="after new tests")
    args = ap.parse_args()
    bad = [m for m in args.modules if m not in MODULES]
    if bad:
        ap.error(f"unknown module(s) {', '.join(bad)}; choose from {', '.join(MODULES)}")
    scratch = args.scratch.resolve()
    if scratch == ROOT or ROOT in scratch.parents:
        ap.error("--scratch must be outside the repository: cosmic-ray edits files in place")
    cosmic_ray = shutil.which("cosmic-ray") or ap.error("cosmic-ray is not installed")
    scratch.mkdir(parents=True, exist_ok=True)
    copy_tree(scratch)
    env = dict(os.environ, PYTHONPATH=str(scratch))
    for name in args.modules or MODULES:
        path, tests = MODULES[name]
        cfg, db = scratch / f"cr_{name}.toml", scratch / f"cr_{name}.sqlite"
        cfg.write_text(
            f'[cosmic-ray]\nmodule-path = "{path}"\ntimeout = {args.timeout}\n'
            f'excluded-modules = []\ntest-command = "{PYTEST} {tests}"\n\n'
            '[cosmic-ray.distributor]\nname = "local"\n'
        )
        if not db.exists():
            subprocess.run([cosmic_ray, "init", str(cfg), str(db)], cwd=scratch, check=True)
            n_run, n_skip = mark_skipped(db)
            print(f"{name}: {n_run} mutants to run, {n_skip} skipped", flush=True)
        elif args.rerun_survivors:
            con = sqlite3.connect(db)
            con.execute("DELETE FROM work_results WHERE test_outcome = 'SURVIVED'")
            con.commit()
        subprocess.run(["nice", "-n", "15", cosmic_ray, "exec", str(cfg), str(db)], cwd=scratch,
                       env=env, check=True)  # fmt: skip
        s = summary(db)
        print(f"{name} ({path}): killed {s['killed']}, timeout {s['timeout']}, survived "
              f"{s['survived']}, other {s['other']}, score {s['score']}")  # fmt: skip
        for row, d, op in s["survivors"]:
            print(f"  survivor line {row} in {d}: {op}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
