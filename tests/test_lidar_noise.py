"""The LIDAR's noise model in the mapper and the SLAM back end (issue 12): a return's height error
from the range error along its beam (the LMS151's 12 mm 1-sigma and +-30 mm systematic) and the
pointing error across it, whichever way the beam points; the hexapod's D435 model unchanged,
bit for bit, in the back end."""

import numpy as np
import pytest
from test_slam_pipeline import X_BC, _out_and_back, _scan

from hexdrake.localization.params import LoopClosureParams
from hexdrake.mapping import MapParams
from hexdrake.mapping.elevation_map import ElevationMap
from hexdrake.mapping.fusion import cloud_height_sigma, height_sigma, lidar_height_sigma
from hexdrake.scenarios import load_scenario
from hexdrake.slam import pipeline as pipeline_module
from hexdrake.slam.pipeline import MappingPipeline
from hexdrake.systems.cloud_mapper_system import mount_frame

SR, SYS, ANG = 0.012, 0.03, 0.003


@pytest.mark.timeout(30)
def test_the_lidar_height_sigma_in_closed_form():
    var_r = SR**2 + SYS**2 / 3  # the bias uniform within +-30 mm: variance 0.03^2 / 3
    # straight down: the range error is the height error
    assert lidar_height_sigma(2.0, -1.0, SR, SYS, ANG) == pytest.approx(np.sqrt(var_r))
    # level: only the pointing error, r times the angle
    assert lidar_height_sigma(8.0, 0.0, SR, SYS, ANG) == pytest.approx(8.0 * ANG)
    # 30 deg down at 4 m: sin^2 of the range variance plus cos^2 of the pointing's
    s = lidar_height_sigma(4.0, -0.5, SR, SYS, ANG)
    assert s == pytest.approx(np.sqrt(0.25 * var_r + 0.75 * (4.0 * ANG) ** 2))
    assert lidar_height_sigma(0.0, 0.0, 0.0, 0.0, 0.0) == pytest.approx(1e-3)  # a floor
    # the horizontal error seen through an edge's slope k: k = 1, the whole position variance,
    # whichever way the beam points
    for up in (-1.0, -0.5, 0.0, 0.3):
        s1 = lidar_height_sigma(4.0, up, SR, SYS, ANG, edge_slope=1.0)
        assert s1 == pytest.approx(np.sqrt(var_r + (4.0 * ANG) ** 2))
    # k = 2, 30 deg down at 4 m: the horizontal part (cos^2 of the range variance, sin^2 of
    # the pointing's) four times over
    s2 = lidar_height_sigma(4.0, -0.5, SR, SYS, ANG, edge_slope=2.0)
    horizontal = 0.75 * var_r + 0.25 * (4.0 * ANG) ** 2
    assert s2 == pytest.approx(np.sqrt(s**2 + 4.0 * horizontal))


@pytest.mark.timeout(30)
def test_a_return_behind_the_robot_is_as_good_as_one_ahead():
    # the LIDAR's frame C: +z_C forward, +y_C down (mount_frame); the robot level
    R_WC = mount_frame([0.25, 0.0, 0.3]).rotation().matrix()
    prm = load_scenario("mine-small").mapping
    assert prm.noise_model == "lidar"
    assert (prm.lidar_range_sigma, prm.lidar_systematic) == (SR, SYS)  # from its LMS151
    ahead, behind = np.array([[0.3, 0.4, 3.0]]), np.array([[0.3, 0.4, -3.0]])
    s_ahead = cloud_height_sigma(prm, ahead, R_WC)
    np.testing.assert_allclose(cloud_height_sigma(prm, behind, R_WC), s_ahead)
    r = np.linalg.norm(ahead)
    assert prm.lidar_edge_slope == 1.0
    np.testing.assert_allclose(s_ahead, lidar_height_sigma(r, -0.4 / r, SR, SYS, ANG, 1.0))
    # the D435 model on the depth along z_C (what the back end used): a negative depth for the
    # return behind (a negative sigma), and 3 times the LIDAR's sigma for the one ahead (7
    # times its height error alone)
    d435 = MapParams()
    assert height_sigma(-3.0, d435.noise_a, d435.noise_b, d435.noise_c, d435.noise_lateral) < 0
    assert cloud_height_sigma(d435, ahead, R_WC)[0] > 3 * s_ahead[0]
    alone = lidar_height_sigma(r, -0.4 / r, SR, SYS, ANG)
    assert cloud_height_sigma(d435, ahead, R_WC)[0] > 5 * alone


@pytest.mark.timeout(30)
def test_the_mapper_fuses_a_lidar_return_with_its_variance():
    prm = MapParams(resolution=0.15, sensor_range=10.0, noise_model="lidar")
    m = ElevationMap(prm)
    sensor = np.array([0.0, 0.0, 1.0])
    pts = np.array([[3.05, 0.05, 0.1], [-2.95, 0.05, 0.2]])  # one ahead, one behind
    m.insert(pts, sensor, R_WC=np.eye(3))
    d = m.dense(-3.3, -0.3, 3.3, 0.3)
    for p in pts:
        ij = d.world_to_index(p[:2])
        v = p - sensor
        r = np.linalg.norm(v)
        assert d.elevation[ij[0], ij[1]] == pytest.approx(p[2])
        expect = lidar_height_sigma(r, v[2] / r, SR, SYS, ANG, prm.lidar_edge_slope) ** 2
        assert d.variance[ij[0], ij[1]] == pytest.approx(expect, rel=1e-5)
    with pytest.raises(ValueError, match="noise_model"):
        ElevationMap(MapParams(noise_model="sonar"))


def _run(monkeypatch=None, old=False, params=None):
    if old:  # the back end's line before issue 12, verbatim
        monkeypatch.setattr(
            pipeline_module,
            "cloud_height_sigma",
            lambda prm, p_C, R: height_sigma(
                p_C[:, 2], prm.noise_a, prm.noise_b, prm.noise_c, prm.noise_lateral
            ),
        )
    truth, odom, _ = _out_and_back()
    truth, odom = truth[:14], odom[:14]  # 1.3 m out: two submaps, one closed
    lc = LoopClosureParams(min_age=2.0, attempt_period_s=0.0, submap_distance=1.0, drift_xy=0.06)
    pipe = MappingPipeline(params or MapParams(resolution=0.05), X_BC, lc)
    st = pipe.initial_state()
    for k, (X, T) in enumerate(zip(odom, truth, strict=True)):
        pipe.update(st, float(k), X, _scan(T))
    return st


@pytest.mark.timeout(120)
def test_the_hexapods_back_end_is_bit_identical(monkeypatch):
    new = _run()
    with monkeypatch.context() as mp:
        ref = _run(mp, old=True)
    assert new.submaps.keys() == ref.submaps.keys() and len(new.submaps) >= 1
    for k in new.submaps:
        assert np.array_equal(new.submaps[k].sigma, ref.submaps[k].sigma)
        assert np.array_equal(new.submaps[k].points, ref.submaps[k].points)
    assert np.array_equal(new.correction(), ref.correction())
    a, b = new.map.dense_all(), ref.map.dense_all()
    for name in ("elevation", "variance", "cell_class"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=name != "cell_class")


@pytest.mark.timeout(120)
def test_the_back_end_keeps_the_lidar_sigma_of_its_points(monkeypatch):
    from hexdrake.slam.submap import Submap

    seen = []
    add = Submap.add_scan

    def spy(self, t, s, X_WB, X_BC_, points_C, sigma_C):
        seen.append((np.asarray(X_WB) @ X_BC_, points_C.copy(), sigma_C.copy()))
        return add(self, t, s, X_WB, X_BC_, points_C, sigma_C)

    monkeypatch.setattr(Submap, "add_scan", spy)
    st = _run(params=MapParams(resolution=0.05, noise_model="lidar"))
    assert len(seen) > 10 and len(st.submaps) >= 1
    # each scan's returns: their range and their beam's vertical (the pose the pipeline had:
    # its corrected one, a rounding off the submap frame's seen here)
    for X_WC, p_C, sigma in seen:
        r = np.linalg.norm(p_C, axis=1)
        up = (p_C @ X_WC[:3, :3].T)[:, 2] / r
        np.testing.assert_allclose(sigma, lidar_height_sigma(r, up, SR, SYS, ANG, 1.0), rtol=1e-6)
