"""Turning in place only where the circumscribed circle is free (issue 12): the tracked robot's
turn sweeps its half-diagonal (0.52 m), wider than the 0.35 m its path keeps from obstacles."""

import math

import numpy as np
import pytest

from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.planning.follower import PathFollower
from hexdrake.planning.params import FollowerParams


def params(**kw) -> FollowerParams:
    base = dict(v_max=0.5, w_max=0.8, a_max=1.0, dw_max=4.0, turn_radius=0.52,
                turn_backoff=0.3, backoff_speed=0.05, slow_gain=0.0)  # fmt: skip
    base.update(kw)
    return FollowerParams(**base).validate()


@pytest.mark.timeout(30)
def test_a_wanted_turn_in_place_backs_off_straight_while_the_circle_is_not_free():
    f = PathFollower(params())
    f.set_path(np.array([[-1.0, 0.0]]))  # the goal is behind: a turn in place is wanted
    v, w = f.update([0.0, 0.0], 0.0, 0.05, turn_free=False)
    assert v < 0 and w == 0.0  # straight back, no turn
    for _ in range(200):
        v, w = f.update([0.0, 0.0], 0.0, 0.05, turn_free=False)
        if w != 0.0:
            break
    # after turn_backoff (0.3 m at 5 cm/s: 6 s) it turns anyway, counted as cramped
    assert f.cramped_turns == 1 and w != 0.0 and v <= 0.0
    g = PathFollower(params())
    g.set_path(np.array([[-1.0, 0.0]]))
    v, w = g.update([0.0, 0.0], 0.0, 0.05, turn_free=True)
    assert v == 0.0 and w != 0.0 and g.cramped_turns == 0  # free: it turns on the spot
    h = PathFollower(params(turn_radius=0.0))  # the hexapod's: turns anywhere
    h.set_path(np.array([[-1.0, 0.0]]))
    assert h.update([0.0, 0.0], 0.0, 0.05, turn_free=False)[1] != 0.0


def _snapshot(wall_x: float) -> MapSnapshot:
    """Traversable 4 x 4 m at 5 cm around the origin, a wall of untraversable cells at x >=
    wall_x."""
    res, n = 0.05, 80
    origin = np.array([-2.0, -2.0])
    cls = np.full((n, n), CellClass.TRAVERSABLE, np.uint8)
    x = origin[0] + (np.arange(n) + 0.5) * res
    cls[x >= wall_x, :] = CellClass.UNTRAVERSABLE
    z = np.zeros((n, n))
    return MapSnapshot(DenseLayers(z, z, cls, z, origin, res))


@pytest.mark.timeout(60)
def test_the_follower_system_sees_the_circle_free_only_half_a_diagonal_from_a_wall():
    from hexdrake.systems.path_follower_system import PathFollowerSystem

    system = PathFollowerSystem(params())
    context = system.CreateDefaultContext()
    # the wall's first cell centres at 0.425, 0.475 and 0.575 m (5 cm cells)
    for wall_x, free in ((0.40, False), (0.45, False), (0.55, True)):
        system.GetInputPort("map").FixValue(context, _snapshot(wall_x))
        assert system._turn_free(context, np.zeros(2)) is free, wall_x
    assert math.hypot(0.425, 0.30) == pytest.approx(0.52, abs=0.01)


@pytest.mark.timeout(30)
def test_the_tracked_scenarios_turn_in_place_only_where_the_circle_is_free():
    from hexdrake.scenarios import load_scenario, load_scenario_text

    s = load_scenario("mine-small")
    assert s.follower.turn_radius == pytest.approx(math.hypot(0.425, 0.30))
    assert load_scenario_text("name: h\n").follower.turn_radius == 0.0  # the hexapod's


@pytest.mark.timeout(60)
def test_it_backs_off_only_onto_known_traversable_ground():
    from hexdrake.systems.path_follower_system import PathFollowerSystem

    system = PathFollowerSystem(params())
    context = system.CreateDefaultContext()
    # facing -x, the wall at x >= 0.40 is behind it; facing +x, the ground behind is free
    system.GetInputPort("map").FixValue(context, _snapshot(0.40))
    assert system._back_free(context, np.zeros(2), math.pi) is False
    assert system._back_free(context, np.zeros(2), 0.0) is True
    f = PathFollower(params())
    f.set_path(np.array([[-1.0, 0.0]]))
    v, w = f.update([0.0, 0.0], 0.0, 0.05, turn_free=False, back_free=False)
    assert v == 0.0 and w != 0.0 and f.cramped_turns == 1  # nowhere to back: it turns
