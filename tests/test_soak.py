"""The soak (issue 16): the localization trial's trail driver walks the kinematic hexapod round one
closed trail with the mapper and the SLAM back end running. The slow test soaks two simulated
hours and asserts the memory flat after the first lap and no growth of the map update time; the
others check the figures on hand-built samples and a short soak's plumbing."""

import math

import numpy as np
import pytest

from hexdrake.diagrams.localization_trial import TrailParams
from hexdrake.diagrams.soak import lap_duration
from hexdrake.runs.soak import run_soak, soak_figures
from hexdrake.scenarios import load_scenario

# Memory the soak may add after its first lap over two hours (MB). Nothing of the stack should
# grow on a revisited trail: the back end reuses the first lap's pose-graph nodes (docs/slam.md,
# step 6a) and its timing records are bounded. What still moves is outside it: the allocator's
# slack around the depth images (1.2 MB each) and map tiles, and the renderer's, which with the
# back end off grew 16 MB in the first 15 simulated minutes and then levelled (measured; the
# camera alone: 8.5 MB in 10 minutes). 20 MB leaves room for that. A leak of one depth cloud
# per update (~100 kB) would pass it in 40 s of simulated time, one of a kilobyte per update
# (36 MB) within the two hours.
RSS_GROWTH_BOUND_MB = 20.0


def samples(lap_s, t, rss, med):
    return {
        "lap_s": lap_s,
        "wall_s": 1.0,
        "samples": [
            {
                "t_s": a,
                "rss_mb": b,
                "update_ms_median": c,
                "update_cpu_ms_median": c / 2,
                "kept_megabytes": 1.0,
                "closures_accepted": 3,
                "position_error_m": 0.01,
            }
            for a, b, c in zip(t, rss, med, strict=True)
        ],  # fmt: skip
    }


@pytest.mark.timeout(30)
def test_a_lap_of_the_trail_driver_in_closed_form():
    """Two 1.2 m and two 0.8 m legs at 0.1 m/s, four quarter turns at 0.3 rad/s, eight 0.5 s
    pauses."""
    assert lap_duration(TrailParams()) == pytest.approx(40.0 + 4 * (math.pi / 2) / 0.3 + 4.0)
    short = TrailParams(length=0.5, width=0.5, speed=0.25, turn_rate=math.pi / 2, pause=0.0)
    assert lap_duration(short) == pytest.approx(8.0 + 4.0)


@pytest.mark.timeout(30)
def test_soak_figures_on_hand_built_samples():
    """RSS rising 10 MB/h after a 65 s lap, update medians 10 ms in the first quarter and 12 ms in
    the last."""
    t = np.arange(60.0, 3601.0, 60.0)  # 60 samples
    rss = np.where(t < 66.0, 400.0, 500.0 + 10.0 * (t - 120.0) / 3600.0)
    med = np.r_[np.full(15, 10.0), np.full(30, 11.0), np.full(15, 12.0)]
    f = soak_figures(samples(65.0, t, rss, med))
    assert f["rss_after_first_lap_mb"] == 500.0  # the first sample past the lap: t = 120 s
    assert f["rss_slope_after_first_lap_mb_per_h"] == pytest.approx(10.0)
    assert f["rss_growth_after_first_lap_mb"] == pytest.approx(10.0 * 3480 / 3600, abs=0.01)
    assert f["update_ms_first_quarter"] == 10.0 and f["update_ms_last_quarter"] == 12.0
    assert f["update_cpu_ms_first_quarter"] == 5.0 and f["update_cpu_ms_last_quarter"] == 6.0
    assert f["laps"] == pytest.approx(3600 / 65)
    with pytest.raises(ValueError, match="within its first lap"):
        soak_figures(samples(65.0, [30.0, 60.0], [1.0, 1.0], [1.0, 1.0]))


@pytest.mark.timeout(240)
def test_a_short_soak_maps_every_period_and_closes_the_loop():
    """A lap and a half: the mapper updates at 5 Hz (35 s x 5 per sample), the back end closes
    loops once the trail is walked again, and the corrected pose stays within a few cm."""
    s = load_scenario("blocks")
    r = run_soak(s, 105.0, sample_s=35.0)
    assert r["laps"] == 2 and r["lap_s"] == pytest.approx(lap_duration(TrailParams()))
    got = r["samples"]
    assert [x["t_s"] for x in got] == [35.0, 70.0, 105.0]
    assert [x["updates"] for x in got] == [175] * 3
    assert all(0 < x["update_cpu_ms_median"] <= x["update_ms_median"] * 1.05 for x in got)
    assert got[0]["closures_accepted"] == 0 < got[-1]["closures_accepted"]
    assert all(x["rss_mb"] > 50 and x["position_error_m"] < 0.1 for x in got)
    assert soak_figures(r)["sim_time_s"] == 105.0


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
def test_two_hour_soak_memory_flat_and_update_time_steady():
    """Two simulated hours (110 laps), kinematic, mapper + SLAM back end. Memory: the resident
    set grows at most RSS_GROWTH_BOUND_MB after the first lap; the back end's kept state stays
    within issue 11's bound (max(5 MB, 10 MB per 100 m)) and flat once the trail is revisited
    (at most 0.5 MB above its value after the first lap). Update time: the median CPU time of
    an update (the mapper's thread: other processes on a loaded machine do not inflate it, as
    they do the wall time) in the last quarter is within 1.5 x + 5 ms of the first quarter's: a
    growth trend, not a speed. The pose graph stops growing once the trail is known (its
    nodes are reused) while the back end keeps registering the pose on it, and the corrected
    pose stays within 10 cm."""
    r = run_soak(load_scenario("blocks"), 7200.0, sample_s=60.0)
    f = soak_figures(r)
    print(f)
    first, last = f["update_cpu_ms_first_quarter"], f["update_cpu_ms_last_quarter"]
    assert last <= 1.5 * first + 5.0, f
    assert f["closures_accepted"] + f["tracking_accepted"] > 100, f
    assert f["nodes_end"] <= f["nodes_after_first_lap"] + 5, f
    assert max(x["position_error_m"] for x in r["samples"]) < 0.10, f
    path_m = 4.0 * f["laps"]  # the 1.2 x 0.8 m trail
    assert f["kept_megabytes_end"] <= max(5.0, 10.0 * path_m / 100.0), f
    assert f["kept_megabytes_end"] <= f["kept_megabytes_after_first_lap"] + 0.5, f
    assert f["rss_growth_after_first_lap_mb"] <= RSS_GROWTH_BOUND_MB, f
