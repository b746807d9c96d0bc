"""Trajectory metrics (thesis 3.1): closed-form cases and a cross-check against evo."""

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexdrake.localization.metrics import MetricsParams, associate, evaluate, gaps, umeyama
from hexdrake.localization.trajectory import (
    Trajectory,
    TrajectoryFormatError,
    parse_tum,
    read_tum,
    write_tum,
)


def _trail(t: np.ndarray) -> Trajectory:
    """A wavy loop with turning heading, roll and pitch."""
    p = np.c_[2 * np.cos(0.3 * t), np.sin(0.3 * t), 0.05 * np.sin(t)]
    eul = np.c_[0.05 * np.sin(0.7 * t), 0.03 * np.cos(0.5 * t), 0.3 * t]
    return Trajectory(t, p, Rotation.from_euler("xyz", eul).as_quat())


def _transform(traj: Trajectory, R: np.ndarray, tr: np.ndarray) -> Trajectory:
    rot = Rotation.from_matrix(R)
    return Trajectory(traj.t, traj.p @ R.T + tr, (rot * Rotation.from_quat(traj.q)).as_quat())


def _noisy_estimate(rng, ref_t, with_gaps=True):
    t = np.arange(0.0, 30.0, 1 / 15) + 0.004  # 15 Hz, a few ms off the reference clock
    if with_gaps:
        t = t[~(((t > 5.0) & (t < 8.5)) | ((t > 20.0) & (t < 21.0)) | (t > 27.0))]
    true = _trail(t)
    p = true.p + np.cumsum(rng.normal(0, 0.002, true.p.shape), axis=0)
    rv = Rotation.from_quat(true.q) * Rotation.from_rotvec(rng.normal(0, 0.01, (len(t), 3)))
    est = Trajectory(t, p, rv.as_quat())
    R = Rotation.from_euler("xyz", [0.1, -0.2, 1.0]).as_matrix()
    return _transform(est, R, np.array([1.0, -2.0, 0.5]))  # in its own frame


def test_umeyama_recovers_known_transform():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(50, 3))
    R = Rotation.from_euler("zyx", [0.7, -0.3, 0.2]).as_matrix()
    t = np.array([0.5, -1.0, 2.0])
    R_hat, t_hat = umeyama(src, src @ R.T + t)
    np.testing.assert_allclose(R_hat, R, atol=1e-12)
    np.testing.assert_allclose(t_hat, t, atol=1e-12)


def test_ate_zero_after_alignment_of_a_rigidly_moved_copy():
    ref = _trail(np.arange(0, 20, 0.05))
    R = Rotation.from_euler("z", 2.0).as_matrix()
    est = _transform(ref, R, np.array([3.0, 1.0, 0.0]))
    for align in ("umeyama", "first"):
        m = evaluate(ref, est, MetricsParams(align=align))
        assert m["ate_t_mean"] < 1e-9 and m["rpe_t_mean"] < 1e-9
    m = evaluate(ref, est, MetricsParams(align="none"))
    assert m["ate_t_mean"] > 1.0
    assert m["rpe_t_mean"] < 1e-9  # RPE does not depend on the frame


def test_hand_computed_ate_and_rpe():
    t = np.arange(4.0)
    q = np.tile([0, 0, 0, 1.0], (4, 1))
    ref = Trajectory(t, np.c_[t, 0 * t, 0 * t], q)
    est = Trajectory(t, np.c_[t, [0, 0.3, 0, 0.4], 0 * t], q)
    m = evaluate(ref, est, MetricsParams(align="none"))
    assert m["ate_t_mean"] == pytest.approx(0.7 / 4)
    assert m["ate_t_rmse"] == pytest.approx(np.sqrt(0.25 / 4))
    assert m["rpe_t_mean"] == pytest.approx((0.3 + 0.3 + 0.4) / 3)


def test_association_nearest_within_max_dt():
    ref_t = np.array([0.0, 0.1, 0.2, 0.3])
    i_ref, i_est = associate(ref_t, np.array([-0.5, 0.04, 0.06, 0.21, 0.9]), 0.045)
    assert list(i_ref) == [0, 1, 2] and list(i_est) == [1, 2, 3]


def test_gaps_coverage_and_loc_failed():
    ref = _trail(np.arange(0, 10.001, 0.05))
    # estimate only in [3, 4] and [4.5, 6]: gaps 0-3 (3 s), 6-10 (4 s); 4-4.5 is short
    t = np.r_[np.arange(3, 4.001, 0.1), np.arange(4.5, 6.001, 0.1)]
    est = ref.select(np.searchsorted(ref.t, t - 1e-9))
    m = evaluate(ref, est)
    assert m["track_lost"] == 2
    assert m["coverage"] == pytest.approx(1 - 7 / 10)
    assert m["loc_failed"]
    assert len(gaps(ref.t, ref.t, 2.0)) == 0


@pytest.mark.parametrize("align", ["umeyama", "first", "none"])
def test_metrics_equal_evo_on_trajectories_with_gaps(align):
    evo_metrics = pytest.importorskip("evo.core.metrics")
    from evo.core import sync
    from evo.core.trajectory import PoseTrajectory3D

    rng = np.random.default_rng(7)
    ref = _trail(np.arange(0.0, 30.0, 0.05))  # 20 Hz reference
    est = _noisy_estimate(rng, ref.t)
    ours = evaluate(ref, est, MetricsParams(align=align, max_dt=0.02))

    def to_evo(tr):
        q_wxyz = np.c_[tr.q[:, 3], tr.q[:, :3]]
        return PoseTrajectory3D(positions_xyz=tr.p, orientations_quat_wxyz=q_wxyz, timestamps=tr.t)

    e_ref, e_est = sync.associate_trajectories(to_evo(ref), to_evo(est), max_diff=0.02)
    assert e_ref.num_poses == ours["pairs"]
    if align == "umeyama":
        e_est.align(e_ref, correct_scale=False)
    elif align == "first":
        e_est.align_origin(e_ref)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((e_ref, e_est))
    rpe = evo_metrics.RPE(
        evo_metrics.PoseRelation.translation_part, 1.0, evo_metrics.Unit.frames, all_pairs=False
    )
    rpe.process_data((e_ref, e_est))
    stat = evo_metrics.StatisticsType
    assert ours["ate_t_mean"] == pytest.approx(ape.get_statistic(stat.mean), rel=1e-9)
    assert ours["ate_t_rmse"] == pytest.approx(ape.get_statistic(stat.rmse), rel=1e-9)
    assert ours["rpe_t_mean"] == pytest.approx(rpe.get_statistic(stat.mean), rel=1e-9)
    assert ours["track_lost"] == 2  # 5-8.5 s and 27-29.95 s; 20-21 s is shorter than 2 s
    assert ours["coverage"] == pytest.approx(1 - (3.5 + 2.95) / ref.t[-1], abs=0.01)


def test_rpe_time_delta():
    t = np.arange(41) * 0.125  # exact in binary: pairs are exactly 1 s apart
    q = np.tile([0, 0, 0, 1.0], (len(t), 1))
    ref = Trajectory(t, np.c_[t, 0 * t, 0 * t], q)
    est = Trajectory(t, np.c_[1.1 * t, 0 * t, 0 * t], q)  # 10 % too long
    m = evaluate(ref, est, MetricsParams(align="none", rpe_delta_t=1.0))
    assert m["rpe_t_mean"] == pytest.approx(0.1, rel=1e-6)


def test_tum_round_trip_and_errors(tmp_path):
    ref = _trail(np.arange(0, 2, 0.1))
    write_tum(tmp_path / "a.tum", ref)
    back = read_tum(tmp_path / "a.tum")
    np.testing.assert_allclose(back.p, ref.p, atol=1e-6)
    np.testing.assert_allclose(np.abs(np.sum(back.q * ref.q, 1)), 1.0, atol=1e-6)
    with pytest.raises(TrajectoryFormatError, match=r"f.tum:3: expected 8 numbers"):
        parse_tum("# c\n0 0 0 0 0 0 0 1\n1 2 3\n", "f.tum")
    with pytest.raises(TrajectoryFormatError, match=r"f.tum:2: 'abc' is not a number"):
        parse_tum("0 0 0 0 0 0 0 1\n1 abc 0 0 0 0 0 1\n", "f.tum")
    with pytest.raises(TrajectoryFormatError, match=r"f.tum:2: timestamp"):
        parse_tum("1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n", "f.tum")
    with pytest.raises(TrajectoryFormatError, match=r"f.tum:1: quaternion"):
        parse_tum("1 0 0 0 0 0 0 0\n", "f.tum")


def _run(*argv):
    return subprocess.run(
        [sys.executable, "-m", "hexdrake", "evaluate-trajectory", *argv],
        capture_output=True,
        text=True,
    )


def test_evaluate_trajectory_command(tmp_path):
    rng = np.random.default_rng(3)
    ref = _trail(np.arange(0.0, 30.0, 0.05))
    est = _noisy_estimate(rng, ref.t)
    write_tum(tmp_path / "ref.tum", ref)
    write_tum(tmp_path / "est.tum", est)
    r = _run(str(tmp_path / "ref.tum"), str(tmp_path / "est.tum"), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(out) == {
        "ate_t_mean", "ate_t_rmse", "rpe_t_mean", "pairs", "track_lost", "coverage", "loc_failed",
    }  # fmt: skip
    expect = evaluate(read_tum(tmp_path / "ref.tum"), read_tum(tmp_path / "est.tum"))
    assert out["ate_t_mean"] == pytest.approx(expect["ate_t_mean"])
    assert out["pairs"] == expect["pairs"] and out["track_lost"] == 2

    (tmp_path / "bad.tum").write_text("0 0 0 0 0 0 0 1\n0.1 0 0 nan-ish 0 0 0 1\n")
    r = _run(str(tmp_path / "ref.tum"), str(tmp_path / "bad.tum"), "--align", "first")
    assert r.returncode != 0
    assert "bad.tum:2" in r.stderr and "Traceback" not in r.stderr
