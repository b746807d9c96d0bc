"""Stage state lives in the Drake Context (issue: SLAM back end / Context state): two contexts of
one system are independent, and a fresh context starts from the initial state."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from hexdrake.localization.params import LocalizationConfig, SensorsConfig
from hexdrake.systems.localization_system import LocalizationSystem

pytestmark = pytest.mark.timeout(60)


def test_fused_filters_of_two_contexts_are_independent():
    X0 = RigidTransform(RollPitchYaw(0, 0, 0.0), [1.0, 2.0, 0.1])
    sys = LocalizationSystem(LocalizationConfig(), SensorsConfig(), X0, "vo_fused")
    a, b = sys.CreateDefaultContext(), sys.CreateDefaultContext()
    for ctx in (a, b):
        sys.GetInputPort("linear_acceleration").FixValue(ctx, [0.0, 0.0, 9.81])
        sys.GetInputPort("vo_stamp").FixValue(ctx, [-1.0])
        sys.GetInputPort("vo_tracked").FixValue(ctx, [0.0])
        sys.GetInputPort("X_WB_vo").FixValue(ctx, X0)
    sys.GetInputPort("angular_velocity").FixValue(a, [0.0, 0.0, 0.5])  # a turns ...
    sys.GetInputPort("angular_velocity").FixValue(b, [0.0, 0.0, 0.0])  # ... b stands still
    from pydrake.systems.analysis import Simulator

    Simulator(sys, a).AdvanceTo(1.0)
    yaw = RollPitchYaw(sys.GetOutputPort("pose_estimate").Eval(a).rotation()).yaw_angle()
    assert yaw == pytest.approx(0.5, abs=0.02)  # 1 s at 0.5 rad/s
    b_pose = sys.GetOutputPort("pose_estimate").Eval(b)
    assert np.allclose(b_pose.GetAsMatrix4(), X0.GetAsMatrix4(), atol=1e-9)
    assert sys.fusion(b).t_imu == 0.0 and sys.fusion(a).t_imu == pytest.approx(1.0, abs=0.01)
    fresh = sys.CreateDefaultContext()
    assert sys.fusion(fresh).t_imu == 0.0


def test_a_map_copy_shares_the_tiles_an_update_does_not_touch():
    """Copy-on-write: after a deep copy and a local insert into the copy, the copy's untouched
    chunks are the very arrays of the original, the touched ones are new, and the original
    reads as before."""
    import copy

    from hexdrake.mapping import ElevationMap, MapParams

    m = ElevationMap(MapParams(resolution=0.1, window_size=4.0))
    rng = np.random.default_rng(0)
    for x0 in np.arange(0.0, 200.0, 2.0):  # a 200 m strip: many chunks of tiles
        pts = np.c_[rng.uniform(x0, x0 + 2, 2000), rng.uniform(0, 2, 2000), np.zeros(2000)]
        m.insert(pts, [x0 + 1, 1.0, 1.0])
    m.process([1.0, 1.0])
    before = m.dense(0.0, 0.0, 200.0, 2.0)
    c = copy.deepcopy(m)
    far = np.c_[rng.uniform(190, 192, 500), rng.uniform(0, 2, 500), np.full(500, 0.3)]
    c.insert(far, [191.0, 1.0, 1.0])
    c.process([191.0, 1.0])
    pool_m, pool_c = m._tree.elevation, c._tree.elevation
    shared = [a is b for a, b in zip(pool_m.chunks, pool_c.chunks, strict=False)]
    assert len(shared) > 4 and any(shared) and not all(shared)
    assert sum(shared) >= len(shared) - 3  # only the chunks around x = 190 m were copied
    after = m.dense(0.0, 0.0, 200.0, 2.0)
    for name in ("elevation", "variance", "cell_class"):
        assert np.array_equal(getattr(before, name), getattr(after, name), equal_nan=True)
    assert np.nanmax(c.dense(189.0, 0.0, 193.0, 2.0).elevation) > 0.2
    assert np.nanmax(m.dense(189.0, 0.0, 193.0, 2.0).elevation) < 0.1
