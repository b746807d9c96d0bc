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
