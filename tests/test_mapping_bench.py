"""`hexdrake bench mapping --quick --json` runs and prints the agreed keys (no timing asserts)."""

import argparse
import json
import re

import pytest

from hexdrake.commands import bench_mapping


@pytest.mark.timeout(300)
def test_bench_mapping_quick_json(capsys):
    parser = argparse.ArgumentParser()
    bench_mapping.add_arguments(parser)
    args = parser.parse_args(["--quick", "--json", "--tiles", ""])
    assert bench_mapping.main(args) == 0
    out = capsys.readouterr().out.strip().splitlines()
    result = json.loads(out[-1])
    keys = ("insert_ms", "full_update_ms", "cache_build_ms", "corridor_map_mb", "corridor_grid_mb")
    for key in keys + ("octomap_insert_ms",):
        assert key in result
    for key in keys:
        assert result[key] > 0
    # the quick corridor: a 14.14 m map at 10 cm is 141^2 cells of 9 B on a uniform grid
    assert result["corridor_grid_mb"] == 141 * 141 * 9 / 2**20
    assert result["corridor_known_cells"] > 0.9 * 20 * 2 / 0.01
    # the table above the JSON line shows the same figures, each on its own labelled row
    table = out[:-1]
    for key in keys:
        rows = [m for line in table if (m := re.match(rf"{key} \(.*\)\s+([-\d.]+)\s", line))]
        assert len(rows) == 1, f"no table row for {key}"
        assert float(rows[0].group(1)) == pytest.approx(result[key], abs=0.006)
