"""The output folder of a run (`--out`): checked before anything starts (creatable, writable, not
a file, not holding a previous run unless it is to be overwritten), and cleared of a previous
run's files so a folder never mixes two runs. The files themselves are written atomically
(hexdrake.atomic) by hexdrake.runs.exploration.write_outputs.
"""

import contextlib
import fnmatch
import os
import tempfile
from pathlib import Path

# What a run writes into its folder (exploration.write_outputs, the report, the Meshcat "Save
# map" button) and leaves behind when killed mid-write: `--overwrite` removes these and nothing
# else, so a user's own files in the folder survive.
RUN_FILE_PATTERNS = (
    "metrics.json",
    "map.npz",
    "map.png",
    "trajectory_true.tum",
    "trajectory_est.tum",
    "replay.html",
    "diagram.svg",
    "diagram.dot",
    "map_t*.hxmap",
    "trajectory.png",
    "errors.png",
    "coverage.png",
    "coverage.csv",
    "scenario.yaml",
    "run_info.json",
    "report.html",
    ".*.tmp",  # hexdrake.atomic's temporaries of a run that was killed while writing
)
# `explore --record-mapper-inputs` records into this subfolder (hexdrake.slam.recording): a
# previous run's recording is removed with its files, so a folder never mixes two runs' inputs
RECORDING_DIR = "mapper_inputs"
RECORDING_PATTERNS = ("meta.json", "chunk_[0-9][0-9][0-9][0-9][0-9][0-9].npz", ".*.tmp")


class OutputDirError(ValueError):
    """An --out folder a run cannot or must not write to; the message says why and what to do."""


def check_out_dir(path, *, overwrite: bool = False) -> Path:
    """Makes sure a run can write its outputs to folder `path` before it starts: creates it if
    needed, and raises OutputDirError if it is a file (or under one), cannot be created or
    written, or holds a previous run (a metrics.json) and `overwrite` is false."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputDirError(f"--out {out}: is a file, not a folder; give a folder for the outputs")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise OutputDirError(
            f"--out {out}: a part of the path is a file, not a folder; give a folder for the outputs"
        ) from None
    except OSError as e:
        raise OutputDirError(f"--out {out}: cannot create the folder ({e.strerror})") from None
    try:  # os.access is not enough: read-only mounts, ACLs, root
        fd, probe = tempfile.mkstemp(prefix=".hexdrake-probe.", suffix=".tmp", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputDirError(f"--out {out}: the folder is not writable ({e.strerror})") from None
    if (out / "metrics.json").exists() and not overwrite:
        raise OutputDirError(
            f"--out {out}: holds a previous run (metrics.json); give another folder, or "
            "--overwrite to remove that run's files first"
        )
    return out


def _matching(folder: Path, patterns) -> list[Path]:
    if not folder.is_dir():
        return []
    return [
        p
        for p in folder.iterdir()
        if p.is_file() and any(fnmatch.fnmatchcase(p.name, pat) for pat in patterns)
    ]


def previous_run_files(path) -> list[Path]:
    """The files of RUN_FILE_PATTERNS in folder `path` and of RECORDING_PATTERNS in its
    RECORDING_DIR (regular files only, no other subfolders)."""
    out = Path(path)
    return sorted(
        _matching(out, RUN_FILE_PATTERNS) + _matching(out / RECORDING_DIR, RECORDING_PATTERNS)
    )


def remove_previous_run(path) -> list[Path]:
    """Removes a previous run's files from folder `path` (metrics.json last, so a removal cut
    short still shows a run there); returns what was removed."""
    files = previous_run_files(path)
    files.sort(key=lambda p: p.name == "metrics.json")
    for p in files:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    with contextlib.suppress(OSError):  # only when empty: a user's own files stay
        (Path(path) / RECORDING_DIR).rmdir()
    return files
