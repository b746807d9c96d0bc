"""The robots of a team (issue 14): a scenario's `robots:` entries, or N robots at the documented
offsets (`multi.offsets`, in the start pose's frame) from `robot.start` when it lists none."""

import copy
import dataclasses
import math

from hexdrake.scenarios import RobotConfig, Scenario, apply_platform


def team_robots(scenario: Scenario, n: int | None = None) -> list[RobotConfig]:
    """The first n robots of the scenario (all of `robots:` when n is None; one robot, `robot:`,
    when it lists none). Without `robots:`, robot k > 1 is named robot<k> (the first keeps
    robot.name) and starts at multi.offsets[k - 2] from robot.start, with its yaw."""
    listed = list(scenario.robots)
    if n is None:
        n = len(listed) or 1
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"--robots must be a positive number of robots, got {n!r}")
    if listed:
        if n > len(listed):
            raise ValueError(
                f"--robots {n}: scenario {scenario.name} lists {len(listed)} robots "
                f"({', '.join(r.name for r in listed)})"
            )
        return listed[:n]
    offsets = scenario.multi.offsets
    if n - 1 > len(offsets):
        raise ValueError(
            f"--robots {n}: scenario {scenario.name} lists no robots and multi.offsets gives "
            f"starts for {len(offsets) + 1}; list them under robots:"
        )
    base = scenario.robot
    x, y, yaw = base.start
    c, s = math.cos(yaw), math.sin(yaw)
    out = [base]
    for k in range(1, n):
        dx, dy = offsets[k - 1]
        start = [x + c * dx - s * dy, y + s * dx + c * dy, yaw]
        name = f"{base.name}{k + 1}"
        out.append(dataclasses.replace(base, name=name, start=start))
    return out


def robot_scenario(scenario: Scenario, robot: RobotConfig, index: int) -> Scenario:
    """The scenario as robot `index` of the team sees it: its robot section, its own sensor
    noise (each robot drifts on its own: seeds offset by 100 per robot after the first), and
    for a robot of another platform than robot.platform (a mixed team) that platform's values
    of the platform keys (hexdrake.scenarios.PLATFORM_KEYS: its footprint, step, roof rule,
    noise model, follower speeds and localization source; the scenario file's are
    robot.platform's), on the team's map lattice (mapping.resolution) and plant step."""
    # a copy: the team's builder sets each robot's source and plant step in it, never in the
    # caller's scenario
    s = copy.deepcopy(dataclasses.replace(scenario, robot=robot, robots=[]))
    if robot.platform != scenario.robot.platform:  # a mixed team: its platform's keys
        apply_platform(s, robot.platform, lattice=False)
    if index:
        sensors = dataclasses.replace(scenario.sensors)
        for name in ("imu", "gnss", "tracking", "reference"):
            sub = getattr(sensors, name)
            setattr(sensors, name, dataclasses.replace(sub, seed=sub.seed + 100 * index))
        s.sensors = sensors
        # a tracked robot's own LIDAR and tracks too (s.robot is the copy's)
        s.robot.tracked.lidar.seed += 100 * index
        s.robot.tracked.odometry.seed += 100 * index
    return s
