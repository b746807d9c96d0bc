"""LocalizationSystem through its ports: pass-through sources and the fused estimate."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource
from sensor_rig import add_free_ball_with_imu

from hexdrake.localization.params import LocalizationConfig, SensorsConfig
from hexdrake.systems.localization_system import LocalizationSystem
from hexdrake.systems.reference_localization import pose_to_pq, pq_to_pose


def test_truth_tracking_and_vo_pass_through():
    X0 = RigidTransform(RollPitchYaw(0, 0, 0.3), [1.0, 2.0, 0.1])
    for source, port in (("truth", "X_WB_true"), ("tracking", "X_WB_tracking"), ("vo", "X_WB_vo")):
        sys = LocalizationSystem(LocalizationConfig(), SensorsConfig(), X0, source)
        ctx = sys.CreateDefaultContext()
        X = RigidTransform(RollPitchYaw(0.1, 0.0, 1.0), [3.0, -1.0, 0.2])
        sys.GetInputPort(port).FixValue(ctx, X)
        sys.GetInputPort("vo_tracked").FixValue(ctx, [0.0])
        out = sys.GetOutputPort("pose_estimate").Eval(ctx)
        assert out.IsExactlyEqualTo(X)
        ok = sys.GetOutputPort("localization_ok").Eval(ctx)[0]
        assert ok == (0.0 if source == "vo" else 1.0)
        assert sys.GetOutputPort("pose_covariance").Eval(ctx).shape == (36,)


def test_unknown_source_is_a_clear_error():
    with pytest.raises(ValueError, match="localization.source must be one of"):
        LocalizationSystem(LocalizationConfig(), SensorsConfig(), RigidTransform(), "gps")


class FakeOdometry(LeafSystem):
    """X_WB_true sampled at 15 Hz with a tracking gap, in the ports of VisualOdometrySystem."""

    def __init__(self, gap):
        super().__init__()
        self.gap = gap
        self._in = self.DeclareAbstractInputPort("X_WB_true", AbstractValue.Make(RigidTransform()))
        self._s = self.DeclareDiscreteState(BasicVector(np.r_[-1.0, 0.0, np.zeros(3), 0, 0, 0, 1]))
        self.DeclarePeriodicDiscreteUpdateEvent(1 / 15, 0.0, self._update)
        tick = {self.discrete_state_ticket(self._s)}
        self.DeclareAbstractOutputPort(
            "X_WB_vo", lambda: AbstractValue.Make(RigidTransform()),
            lambda c, o: o.set_value(pq_to_pose(self._x(c)[2:5], self._x(c)[5:9])),
            prerequisites_of_calc=tick,
        )  # fmt: skip
        self.DeclareVectorOutputPort("vo_tracked", 1, lambda c, o: o.SetAtIndex(0, self._x(c)[1]),
                                     prerequisites_of_calc=tick)  # fmt: skip
        self.DeclareVectorOutputPort("vo_stamp", 1, lambda c, o: o.SetAtIndex(0, self._x(c)[0]),
                                     prerequisites_of_calc=tick)  # fmt: skip

    def _x(self, c):
        return c.get_discrete_state(self._s).get_value()

    def _update(self, context, ds):
        t = context.get_time()
        tracked = not (self.gap[0] <= t < self.gap[1])
        x = self._x(context).copy()
        x[0], x[1] = t, float(tracked)
        if tracked:
            x[2:5], x[5:9] = pose_to_pq(self._in.Eval(context))
        ds.get_mutable_vector(self._s).set_value(x)


def test_vo_fused_follows_the_body_through_an_odometry_gap():
    V, W = np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.0, 0.0])
    builder = DiagramBuilder()
    sensors = SensorsConfig()
    plant, body, imu, truth = add_free_ball_with_imu(builder, sensors.imu)
    vo = builder.AddSystem(FakeOdometry(gap=(4.0, 7.0)))
    builder.Connect(truth.GetOutputPort("X_WB_true"), vo.GetInputPort("X_WB_true"))
    config = LocalizationConfig()
    config.fusion.use_accelerometer = False  # no gravity in this world
    X0 = RigidTransform([1.0, 2.0, 0.5])
    loc = builder.AddSystem(LocalizationSystem(config, sensors, X0, "vo_fused"))
    for port in ("X_WB_vo", "vo_tracked", "vo_stamp"):
        builder.Connect(vo.GetOutputPort(port), loc.GetInputPort(port))
    for port in ("angular_velocity", "linear_acceleration"):
        builder.Connect(imu.GetOutputPort(port), loc.GetInputPort(port))
    cmd = builder.AddSystem(ConstantVectorSource([0.1, 0.0]))
    builder.Connect(cmd.get_output_port(), loc.GetInputPort("velocity_command"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    plant.SetFreeBodyPose(pctx, body, X0)
    plant.SetFreeBodySpatialVelocity(pctx, body, SpatialVelocity(W, V))
    errors = []
    for k in range(1, 101):
        sim.AdvanceTo(0.1 * k)
        lc = loc.GetMyContextFromRoot(ctx)
        X_est = loc.GetOutputPort("pose_estimate").Eval(lc)
        X_true = truth.GetOutputPort("X_WB_true").Eval(truth.GetMyContextFromRoot(ctx))
        errors.append(np.linalg.norm(X_est.translation() - X_true.translation()))
        assert loc.GetOutputPort("localization_ok").Eval(lc)[0] == 1.0
    assert max(errors) < 0.03  # including the 3 s gap, bridged by the motion model
    cov = loc.GetOutputPort("pose_covariance").Eval(loc.GetMyContextFromRoot(ctx)).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(cov) >= -1e-12)


def _gnss_rig(enabled: bool = True, noise_sigma: float = 0.2):
    """vo_fused with no odometry (vo_stamp stays -1), the IMU at rest, a 100 m prior: a GNSS
    fix is the only information, so the first one is taken almost whole (K = 1 - 4e-6)."""
    config = LocalizationConfig()
    config.fusion.initial_position_sigma = 100.0
    sensors = SensorsConfig()
    sensors.gnss.enabled = enabled
    sensors.gnss.noise_sigma = noise_sigma
    loc = LocalizationSystem(config, sensors, RigidTransform([1.0, 2.0, 0.5]), "vo_fused")
    sim = Simulator(loc)
    ctx = sim.get_mutable_context()
    loc.GetInputPort("angular_velocity").FixValue(ctx, np.zeros(3))
    loc.GetInputPort("linear_acceleration").FixValue(ctx, [0.0, 0.0, 9.81])
    loc.GetInputPort("vo_stamp").FixValue(ctx, [-1.0])
    loc.GetInputPort("vo_tracked").FixValue(ctx, [0.0])
    loc.GetInputPort("X_WB_vo").FixValue(ctx, RigidTransform())
    return loc, sim, ctx


def _fix(loc, ctx, stamp, valid, p_W):
    loc.GetInputPort("gnss_stamp").FixValue(ctx, [stamp])
    loc.GetInputPort("gnss_valid").FixValue(ctx, [valid])
    loc.GetInputPort("gnss_position").FixValue(ctx, p_W)


def _outputs(loc, ctx):
    p = loc.GetOutputPort("pose_estimate").Eval(ctx).translation()
    P = loc.GetOutputPort("pose_covariance").Eval(ctx).reshape(6, 6)[:3, :3]
    ok = loc.GetOutputPort("localization_ok").Eval(ctx)[0]
    return p, P, ok


@pytest.mark.timeout(60)
def test_gnss_ports_correct_the_fused_position_once_per_valid_fix():
    sigma = 0.2
    loc, sim, ctx = _gnss_rig(noise_sigma=sigma)
    _fix(loc, ctx, -1.0, 0.0, np.zeros(3))  # no fix yet
    sim.AdvanceTo(0.5)
    p, P, ok = _outputs(loc, ctx)
    np.testing.assert_allclose(p, [1.0, 2.0, 0.5], atol=1e-9)  # nothing to move it
    assert ok == 0.0 and P[0, 0] > 100.0**2  # 100 m: not localized
    # The receiver's fix of t = 0.5 s arrives; the update just after it takes it.
    z1 = np.array([1.3, 1.8, 0.6])
    _fix(loc, ctx, 0.5, 1.0, z1)
    sim.AdvanceTo(0.5 + 2e-4)
    p, P, ok = _outputs(loc, ctx)
    np.testing.assert_allclose(p, z1, atol=1e-5)
    # posterior variance 100^2 s^2 / (100^2 + s^2) = s^2 (1 - 4e-6): the scenario's noise_sigma
    np.testing.assert_allclose(np.diag(P)[:2], sigma**2, rtol=1e-3)
    assert ok == 1.0
    # The same fix held on the port for 0.4 s (80 updates) is not taken again: the variance
    # grows with the process noise instead of shrinking to s^2 / 80.
    sim.AdvanceTo(0.9)
    p, P_prior, _ = _outputs(loc, ctx)
    np.testing.assert_allclose(p, z1, atol=1e-5)
    assert np.all(np.diag(P_prior)[:2] > sigma**2)
    # A new fix flagged invalid (a dropout) is ignored, though the gate would pass it.
    _fix(loc, ctx, 0.9, 0.0, z1 + [0.0, 0.3, 0.0])
    sim.AdvanceTo(0.95)
    np.testing.assert_allclose(_outputs(loc, ctx)[0], z1, atol=1e-5)
    # A new valid fix 0.2 m east: the textbook update with the prior read from the port
    # (5 ms of process noise older than the fix), K = P / (P + s^2) per axis.
    z2 = z1 + [0.2, 0.0, 0.0]
    _, P_prior, _ = _outputs(loc, ctx)
    _fix(loc, ctx, 0.95, 1.0, z2)
    sim.AdvanceTo(0.95 + 2e-4)
    p, P, _ = _outputs(loc, ctx)
    k = P_prior[0, 0] / (P_prior[0, 0] + sigma**2)
    assert 0.4 < k < 0.6
    np.testing.assert_allclose(p, z1 + k * (z2 - z1), atol=2e-4)
    assert P[0, 0] == pytest.approx(P_prior[0, 0] * sigma**2 / (P_prior[0, 0] + sigma**2), rel=0.01)
    # A 25 m outlier fails the Mahalanobis gate and leaves the estimate where it was.
    _fix(loc, ctx, 1.0, 1.0, z2 + [25.0, 0.0, 0.0])
    sim.AdvanceTo(1.0 + 2e-4)
    np.testing.assert_allclose(_outputs(loc, ctx)[0], p, atol=1e-4)


@pytest.mark.timeout(60)
def test_gnss_ports_are_ignored_when_gnss_is_disabled_or_unconnected():
    loc, sim, ctx = _gnss_rig(enabled=False)
    sim.AdvanceTo(0.2)
    _fix(loc, ctx, 0.2, 1.0, [1.3, 1.8, 0.6])
    sim.AdvanceTo(0.4)
    p, P, ok = _outputs(loc, ctx)
    np.testing.assert_allclose(p, [1.0, 2.0, 0.5], atol=1e-9)
    assert ok == 0.0 and P[0, 0] > 100.0**2
    loc, sim, ctx = _gnss_rig(enabled=True)  # enabled, but no receiver connected
    sim.AdvanceTo(0.4)
    p, _, ok = _outputs(loc, ctx)
    np.testing.assert_allclose(p, [1.0, 2.0, 0.5], atol=1e-9)
    assert ok == 0.0


@pytest.mark.timeout(60)
def test_gnss_fix_weights_height_by_the_vertical_noise():
    loc, sim, ctx = _gnss_rig(noise_sigma=0.2)
    sim.AdvanceTo(0.5)
    _fix(loc, ctx, 0.5, 1.0, [1.3, 1.8, 0.6])
    sim.AdvanceTo(0.5 + 2e-4)
    _, P, _ = _outputs(loc, ctx)
    vertical = SensorsConfig().gnss.vertical_noise_sigma  # 0.6 m, what GnssSensor draws on z
    assert P[2, 2] == pytest.approx(vertical**2, rel=1e-3)


@pytest.mark.timeout(30)
def test_tracking_source_is_lost_once_its_newest_pose_is_older_than_lost_after_s():
    """The tracking camera's stamp at 2.0 s: ok at 2.0 and at 2.1 s (age 0.1 = lost_after_s),
    lost at 2.1001 s (localization_ok 0, localization_lost 1); without the stamp connected, or
    before the camera's first sample (stamp -1), it is not lost. lost_after_s <= 0 is refused."""
    sensors = SensorsConfig()
    assert sensors.tracking.lost_after_s == 0.1
    sys = LocalizationSystem(LocalizationConfig(), sensors, RigidTransform(), "tracking")
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("X_WB_tracking").FixValue(ctx, RigidTransform())
    ok, lost = sys.GetOutputPort("localization_ok"), sys.GetOutputPort("localization_lost")
    assert ok.Eval(ctx)[0] == 1.0 and lost.Eval(ctx)[0] == 0.0  # unconnected stamp
    sys.GetInputPort("tracking_stamp").FixValue(ctx, [-1.0])
    ctx.SetTime(0.5)
    assert ok.Eval(ctx)[0] == 1.0 and lost.Eval(ctx)[0] == 0.0  # no sample yet
    sys.GetInputPort("tracking_stamp").FixValue(ctx, [2.0])
    for t, expect in ((2.0, 1.0), (2.1, 1.0), (2.1001, 0.0), (5.0, 0.0)):
        ctx.SetTime(t)
        assert ok.Eval(ctx)[0] == expect and lost.Eval(ctx)[0] == 1.0 - expect, t
    import dataclasses

    bad = dataclasses.replace(
        sensors, tracking=dataclasses.replace(sensors.tracking, lost_after_s=0.0)
    )
    with pytest.raises(ValueError, match="lost_after_s must be a number > 0"):
        LocalizationSystem(LocalizationConfig(), bad, RigidTransform(), "tracking")
