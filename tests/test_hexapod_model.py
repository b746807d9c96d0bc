import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Role, SceneGraph, Sphere
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from hexdrake.locomotion.geometry import LEG_NAMES, PHANTOMX, joint_names
from hexdrake.locomotion.kinematics import body_fk
from hexdrake.locomotion.params import GaitParams
from hexdrake.models import HEXAPOD_SDF

ROOT = Path(__file__).resolve().parent.parent
SDF = HEXAPOD_SDF


@pytest.fixture(scope="module")
def robot():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.002)
    model = Parser(plant).AddModels(str(SDF))[0]
    plant.Finalize()
    return plant, scene_graph, model


def test_generated_sdf_is_up_to_date():
    spec = importlib.util.spec_from_file_location(
        "make_hexapod", ROOT / "models" / "make_hexapod.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    assert SDF.read_text() == mod.make_sdf(), "run `python models/make_hexapod.py`"


def test_model_instance_joints_and_actuators(robot):
    plant, _, model = robot
    assert plant.GetModelInstanceName(model) == "hexapod"
    assert plant.num_actuated_dofs(model) == 18
    actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices(model)]
    assert [a.joint().name() for a in actuators] == joint_names()
    for a in actuators:
        assert a.effort_limit() == pytest.approx(1.5)  # AX-12A stall torque
        assert a.has_controller()  # PdControllerGains: position servo
        assert a.get_controller_gains().p > 0
        joint = a.joint()
        assert joint.velocity_upper_limits()[0] == pytest.approx(59 * 2 * np.pi / 60)
    lo = [plant.GetJointByName(n, model).position_lower_limit() for n in joint_names()]
    hi = [plant.GetJointByName(n, model).position_upper_limit() for n in joint_names()]
    np.testing.assert_allclose(lo, PHANTOMX.lower_limits)
    np.testing.assert_allclose(hi, PHANTOMX.upper_limits)


def test_total_mass_and_inertias(robot):
    plant, _, model = robot
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(model)]
    assert len(bodies) == 1 + 3 * 6
    assert sum(b.default_mass() for b in bodies) == pytest.approx(2.75, abs=1e-9)
    for b in bodies:
        M = b.default_spatial_inertia()
        assert M.IsPhysicallyValid(), b.name()
        I_com = M.Shift(M.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
        eig = np.linalg.eigvalsh(I_com)
        assert eig.min() > 0, b.name()
        # Triangle inequality of principal moments (a real solid).
        assert eig[0] + eig[1] >= eig[2] * (1 - 1e-9), b.name()


def test_sensor_frames(robot):
    plant, _, model = robot
    ctx = plant.CreateDefaultContext()
    body = plant.GetBodyByName("body", model)
    X_BC = plant.GetFrameByName("rgbd_optical", model).CalcPose(ctx, body.body_frame())
    z_C = X_BC.rotation().matrix()[:, 2]
    x_C = X_BC.rotation().matrix()[:, 0]
    assert z_C[0] > 0.8 and z_C[2] < -0.1  # forward, pitched down
    np.testing.assert_allclose(x_C, [0, -1, 0], atol=1e-9)  # +x_C is the robot's right
    # The lower edge of the 58 deg vertical view meets flat ground ~0.3 m ahead of the body.
    pitch = -np.arcsin(z_C[2])
    h = GaitParams().stance_height + X_BC.translation()[2]
    reach = X_BC.translation()[0] + h / np.tan(pitch + np.deg2rad(29.0))
    assert reach == pytest.approx(0.30, abs=0.01)
    X_BT = plant.GetFrameByName("tracking_optical", model).CalcPose(ctx, body.body_frame())
    np.testing.assert_allclose(X_BT.rotation().matrix()[:, 2], [1, 0, 0], atol=1e-9)
    X_BI = plant.GetFrameByName("imu", model).CalcPose(ctx, body.body_frame())
    np.testing.assert_allclose(X_BI.GetAsMatrix4(), np.eye(4), atol=1e-12)


def test_plant_kinematics_match_closed_form(robot):
    plant, _, model = robot
    ctx = plant.CreateDefaultContext()
    body = plant.GetBodyByName("body", model)
    rng = np.random.default_rng(3)
    q = rng.uniform(PHANTOMX.lower_limits, PHANTOMX.upper_limits)
    for name, qi in zip(joint_names(), q, strict=True):
        plant.GetJointByName(name, model).set_angle(ctx, qi)
    expected = body_fk(q)
    for k, leg in enumerate(LEG_NAMES):
        X_BF = plant.GetFrameByName(f"{leg}_foot", model).CalcPose(ctx, body.body_frame())
        np.testing.assert_allclose(X_BF.translation(), expected[k], atol=1e-9)


def test_collision_geometry(robot):
    plant, scene_graph, model = robot
    inspector = scene_graph.model_inspector()
    for leg in LEG_NAMES:
        tibia = plant.GetBodyByName(f"{leg}_tibia_link", model)
        shapes = [inspector.GetShape(g) for g in plant.GetCollisionGeometriesForBody(tibia)]
        spheres = [s for s in shapes if isinstance(s, Sphere)]
        assert len(spheres) == 1 and spheres[0].radius() == pytest.approx(PHANTOMX.foot_radius)
        for g in plant.GetCollisionGeometriesForBody(tibia):
            props = inspector.GetProperties(g, Role.kProximity)
            assert props.HasProperty("hydroelastic", "compliance_type")
            assert props.HasProperty("hydroelastic", "hydroelastic_modulus")
    for name in ["body"] + [f"{leg}_{k}_link" for leg in LEG_NAMES for k in ("coxa", "femur")]:
        assert plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, model))
    assert isinstance(scene_graph, SceneGraph)
