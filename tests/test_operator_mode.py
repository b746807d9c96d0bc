"""The explorer's operator modes on hand-drawn maps: an operator goal is planned with A* and
followed to its end (reached, or unreachable with the reason), then exploration resumes or the
robot waits; pause holds the robot and resume lets it go on; return to start goes back to the
first position seen. Through the ExplorationSystem's ports as well."""

import numpy as np
import pytest

from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.planning import ExplorationMode, Explorer, OperatorRequest, PlannerParams

RES = 0.1
T, U = CellClass.TRAVERSABLE, CellClass.UNTRAVERSABLE


def layers_of(cls):
    cls = np.asarray(cls, dtype=np.uint8)
    z = np.zeros(cls.shape)
    return DenseLayers(z, z, cls, z.copy(), np.zeros(2), RES)


def centre(i, j):
    return np.array([(i + 0.5) * RES, (j + 0.5) * RES])


def walk(ex, s, snap, p, t0, steps, operator=(), speed=0.5, until=None):
    """Steps the explorer at 5 Hz, moving the robot along its path at `speed` m/s (stops when
    until(state) holds)."""
    t = t0
    for _ in range(steps):
        s = ex.step(s, snap, p, t, operator=operator)
        if until is not None and until(s):
            break
        if len(s.path):
            k = int(np.argmin(np.linalg.norm(s.path - p, axis=1)))
            target = s.path[min(k + 1, len(s.path) - 1)]
            d = target - p
            n = np.linalg.norm(d)
            p = p + (d / n * min(n, speed * 0.2) if n > 0 else 0)
        t += 0.2
    return s, p, t


@pytest.mark.timeout(60)
def test_operator_goal_is_planned_followed_and_reached_then_exploring_resumes():
    cls = np.full((30, 30), T)
    cls[10:12, 0:25] = U  # a wall: the A* path goes round it
    snap = MapSnapshot(layers_of(cls), np.array([centre(2, 28)]), 0.0)
    ex = Explorer(PlannerParams())
    p = centre(3, 3)
    s = ex.step(ex.initial_state(), snap, p, 0.0)
    assert s.mode == ExplorationMode.FOLLOWING
    goal = centre(20, 5)
    req = (OperatorRequest(1, "goal", tuple(goal)),)
    s = ex.step(s, snap, p, 0.2, operator=req)
    assert s.mode == ExplorationMode.OPERATOR_GOAL and s.operator_result == "following"
    assert np.allclose(s.path[-1], goal, atol=RES)
    assert np.max(s.path[:, 1]) > 25 * RES  # round the wall's open end
    s, p, t = walk(ex, s, snap, p, 0.4, 150, operator=req, until=lambda s: s.operator_goal is None)
    assert s.operator_result == "reached" and s.operator_command == 1
    assert np.linalg.norm(p - goal) <= PlannerParams().goal_reached_radius
    assert s.mode == ExplorationMode.SELECTING
    s = ex.step(s, snap, p, t + 0.2, operator=req)
    assert s.mode == ExplorationMode.FOLLOWING  # exploring again


@pytest.mark.timeout(60)
def test_unreachable_goal_reports_the_reason_and_waits_when_asked():
    cls = np.full((20, 20), T)
    cls[8:12, 8:12] = U
    snap = MapSnapshot(layers_of(cls), np.zeros((0, 2)), 0.0)
    ex = Explorer(PlannerParams())
    s = ex.step(ex.initial_state(), snap, centre(2, 2), 0.0)
    req = (OperatorRequest(5, "goal", tuple(centre(10, 10)), wait_at_goal=True),)
    s = ex.step(s, snap, centre(2, 2), 0.2, operator=req)
    assert s.operator_result == "unreachable: goal blocked"
    assert s.mode == ExplorationMode.WAITING and len(s.path) == 0
    s = ex.step(s, snap, centre(2, 2), 0.4, operator=req)  # the same request is not redone
    assert s.mode == ExplorationMode.WAITING
    # beyond the map and its window (2 m) too small for a relay 1 m inside its border: the
    # reason says so (a relay is planned in a larger window: tests/test_planning.py)
    req2 = (*req, OperatorRequest(6, "goal", (50.0, 50.0)))
    s = ex.step(s, snap, centre(2, 2), 0.6, operator=req2)
    assert s.operator_command == 6 and s.operator_result.startswith(
        "unreachable: goal outside map: no relay in the window"
    )
    p, t = centre(2, 2), 0.6
    s = ex.step(s, snap, p, t + 0.4, operator=(*req2, OperatorRequest(7, "resume")))
    assert s.mode not in (ExplorationMode.WAITING, ExplorationMode.PAUSED)


@pytest.mark.timeout(60)
def test_pause_holds_and_resume_goes_on_and_return_to_start():
    cls = np.full((30, 30), T)
    snap = MapSnapshot(layers_of(cls), np.array([centre(25, 25)]), 0.0)
    ex = Explorer(PlannerParams())
    start = centre(3, 3)
    s, p, t = walk(ex, ex.initial_state(), snap, start, 0.0, 10)
    assert s.mode == ExplorationMode.FOLLOWING and np.linalg.norm(p - start) > 0.3
    reqs = [OperatorRequest(1, "pause")]
    s = ex.step(s, snap, p, t, operator=reqs)
    assert s.mode == ExplorationMode.PAUSED and len(s.path) == 0 and s.goal is None
    s2, p2, t = walk(ex, s, snap, p, t + 0.2, 10, operator=reqs)
    assert np.array_equal(p2, p) and s2.mode == ExplorationMode.PAUSED  # held
    reqs.append(OperatorRequest(2, "resume"))
    s = ex.step(s2, snap, p, t, operator=reqs)
    assert s.mode == ExplorationMode.FOLLOWING and len(s.path)
    reqs.append(OperatorRequest(3, "return_to_start", wait_at_goal=True))
    s, p, t = walk(ex, s, snap, p, t + 0.2, 100, operator=reqs)
    assert s.operator_result == "reached" and s.mode == ExplorationMode.WAITING
    assert np.linalg.norm(p - start) <= 0.2


@pytest.mark.timeout(120)
def test_exploration_system_takes_operator_requests_through_its_port():
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from hexdrake.systems.exploration_system import ExplorationSystem

    system = ExplorationSystem(PlannerParams())
    ctx = system.CreateDefaultContext()
    cls = np.full((30, 30), T)
    system.GetInputPort("map").FixValue(ctx, MapSnapshot(layers_of(cls), np.zeros((0, 2)), 0.0))
    system.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([0.35, 0.35, 0.0]))
    port = system.GetInputPort("operator_command")
    port.FixValue(ctx, (OperatorRequest(1, "goal", (2.0, 1.0)),))
    sim = Simulator(system, ctx)
    sim.AdvanceTo(0.5)
    status = system.GetOutputPort("status").Eval(ctx)
    assert status["mode"] == "operator_goal" and status["operator_command"] == 1
    assert status["operator_result"] == "following"
    assert np.allclose(system.GetOutputPort("goal").Eval(ctx), [2.0, 1.0])
    path = system.GetOutputPort("path").Eval(ctx)
    assert np.allclose(path[-1], [2.05, 1.05], atol=0.06)
    port.FixValue(ctx, (OperatorRequest(1, "goal", (2.0, 1.0)), OperatorRequest(2, "pause")))
    sim.AdvanceTo(1.0)
    status = system.GetOutputPort("status").Eval(ctx)
    assert status["mode"] == "paused" and status["paused"]
    assert len(system.GetOutputPort("path").Eval(ctx)) == 0
