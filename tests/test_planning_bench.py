"""`hexdrake bench planning` runs on a small window and ends with one JSON line."""

import json

from hexdrake.cli import main


def test_bench_planning_small_json(capsys):
    assert (
        main(
            ["bench", "planning", "--size", "160", "--repeats", "1", "--waypoints", "10", "--json"]
        )
        == 0
    )
    out = capsys.readouterr().out.strip().splitlines()
    data = json.loads(out[-1])
    assert data["bench"] == "planning" and data["size"] == 160
    assert [r["map"] for r in data["astar"]] == ["open", "cluttered", "maze", "tunnel"]
    for r in data["astar"]:
        assert r["path_cells"] > 0 and r["skimage_path_cells"] > 0
