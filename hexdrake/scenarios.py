"""Scenario schema and loading: one typed dataclass describes a whole run (world, robot, stages).

Loaded with `pydrake.common.yaml.yaml_load_typed`, after a validation pass of our own so that an
unknown or misspelled key, or a value of the wrong type, fails with the key's full path and the
file it came from. Every section takes its defaults when absent.
"""

import copy
import dataclasses
import math
import reprlib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from hexdrake.localization.params import LocalizationConfig, SensorsConfig
from hexdrake.locomotion.params import GaitParams
from hexdrake.locomotion.skid_steer import TrackedParams
from hexdrake.mapping.params import MapParams
from hexdrake.models import SCENARIO_DIR
from hexdrake.planning.params import FollowerParams, PlannerParams
from hexdrake.sharing.params import SharingParams
from hexdrake.team.params import MultiConfig
from hexdrake.terrain.config import TerrainConfig

# A scenario file has a few hundred nodes; YAML aliases may repeat a node, but the document they
# expand to is bounded, so a few hundred bytes of nested aliases (a "billion laughs") cannot
# take memory or time in the loaders or in an error message.
MAX_YAML_NODES = 100_000  # scalars + collections of the alias-expanded document
QUOTE_CHARS = 80  # characters of a bad value an error message quotes


class ScenarioError(ValueError):
    """A scenario file that cannot be loaded: names the file, the key and the expected form."""


@dataclass
class RobotConfig:
    name: str = "robot"  # prefixes the robot's LCM channels (<name>/map, ...; issue 13)
    platform: str = "hexapod"  # hexapod | tracked (hexdrake.diagrams.platforms; issue 12)
    start: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # x [m], y [m], yaw [rad]
    gait: GaitParams = field(default_factory=GaitParams)  # hexapod only
    tracked: TrackedParams = field(default_factory=TrackedParams)  # tracked only


# The platforms a scenario may ask for (robot.platform), each with the localization sources it
# has (the first is its default) and the robot.* key only it reads.
PLATFORMS = {
    "hexapod": {"sources": ("tracking", "truth", "vo", "vo_fused"), "own_key": "gait"},
    "tracked": {"sources": ("lidar", "odometry", "truth"), "own_key": "tracked"},
}


@dataclass
class SimulationConfig:
    fidelity: str = "dynamic"  # dynamic (contact dynamics) | kinematic (body moved by command)
    time_step: float = 0.002  # s, discrete MultibodyPlant step
    realtime_rate: float = 0.0  # 0 = as fast as possible


@dataclass
class StageRaise:
    """A stage that raises at a given time (faults.stage_raises)."""

    stage: str = ""  # a system of the exploration diagram by name, e.g. path_follower
    at_s: float = 0.0  # s of simulated time


# The faults of a `faults:` section (docs/faults.md): each a window [t0, t1] of simulated seconds.
FAULT_WINDOWS = ("depth_no_frames", "depth_nan", "tracking_lost", "vo_lost", "imu_stopped")


@dataclass
class FaultsConfig:
    """Faults injected into a run (docs/faults.md). Each window is [t0, t1] in simulated s
    (empty: none); the fault holds for t0 <= t < t1."""

    depth_no_frames: list[float] = field(default_factory=list)  # the depth camera sends nothing
    depth_nan: list[float] = field(default_factory=list)  # every depth pixel is NaN
    tracking_lost: list[float] = field(default_factory=list)  # tracking camera pose frozen
    vo_lost: list[float] = field(default_factory=list)  # the odometry sees featureless images
    imu_stopped: list[float] = field(default_factory=list)  # no new IMU samples
    stage_raises: StageRaise | None = None  # a named stage raises at at_s

    def active(self) -> bool:
        return self.stage_raises is not None or any(getattr(self, k) for k in FAULT_WINDOWS)


@dataclass
class Scenario:
    name: str = "unnamed"
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    mapping: MapParams = field(default_factory=MapParams)
    planning: PlannerParams = field(default_factory=PlannerParams)
    follower: FollowerParams = field(default_factory=FollowerParams)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    sharing: SharingParams = field(default_factory=SharingParams)  # map sharing (issue 13)
    # a team (issue 14): each entry takes robot's keys plus name; empty: the one robot above
    robots: list[RobotConfig] = field(default_factory=list)
    multi: MultiConfig = field(default_factory=MultiConfig)  # the team's link and coordination
    time_limit_s: float = 600.0  # s of simulated time
    # Folder that relative paths in the file (e.g. terrain.heightfield) are resolved against.
    base_dir: str = ""


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


# Keys that existed once: what a scenario using them gets told instead of "unknown key".
REMOVED_KEYS = {
    "localization.map_registration": "the scan-to-map drift correction was folded into the SLAM "
    "back end; use localization.loop_closure (hexdrake.slam, docs/slam.md)",
    "sensors.mapping_rate_hz": "it was never read; the map's update rate (and so the depth "
    "images it takes) is planning.map_period_s",
}


_QUOTE = reprlib.Repr()
_QUOTE.maxlevel, _QUOTE.maxlist, _QUOTE.maxdict = 3, 6, 6
_QUOTE.maxstring, _QUOTE.maxother = QUOTE_CHARS, 40


def _quote(value) -> str:
    """A bounded repr of a value for an error message (never the whole of a large value)."""
    text = _QUOTE.repr(value)
    return text if len(text) <= QUOTE_CHARS else text[: QUOTE_CHARS - 3] + "..."


def _expanded_nodes(text: str, source: str, limit: int = MAX_YAML_NODES) -> int:
    """Nodes of the YAML document once its aliases are expanded, counted from the parser's
    events (aliases are not resolved, so this is linear in the text); raises ScenarioError past
    `limit`."""
    import yaml

    size: dict[str, int] = {}  # anchor -> expanded nodes of the anchored node
    stack: list[list] = [[None, 0]]  # open collections: [anchor, nodes so far]
    try:
        for ev in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(ev, yaml.AliasEvent):
                if ev.anchor not in size:  # undefined or still open (recursive): the loader
                    continue  # reports it
                stack[-1][1] += size[ev.anchor]
            elif isinstance(ev, yaml.ScalarEvent):
                stack[-1][1] += 1
                if ev.anchor is not None:
                    size[ev.anchor] = 1
            elif isinstance(ev, yaml.CollectionStartEvent):
                stack.append([ev.anchor, 1])
            elif isinstance(ev, yaml.CollectionEndEvent):
                anchor, n = stack.pop()
                if anchor is not None:
                    size[anchor] = n
                stack[-1][1] += n
            else:
                continue
            if stack[-1][1] > limit:
                raise ScenarioError(
                    f"{source}: the YAML expands to more than {limit} nodes through its "
                    "aliases (*name); a scenario needs far fewer: write the values out"
                )
    except yaml.YAMLError as e:
        where = str(e).replace('"<unicode string>"', source)
        raise ScenarioError(f"{source}: not valid YAML: {where}") from None
    return stack[0][1]


def _check(schema, data, path: str, source: str) -> None:
    """Walks YAML data against a dataclass schema; raises ScenarioError naming key and file."""
    hints = typing.get_type_hints(schema)
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: '{path or 'top level'}' must be a mapping of keys")
    names = {f.name for f in dataclasses.fields(schema)}
    for key, value in data.items():
        full = f"{path}.{key}" if path else str(key)
        if full in REMOVED_KEYS:
            raise ScenarioError(f"{source}: key '{full}' was removed: {REMOVED_KEYS[full]}")
        if key not in names:
            raise ScenarioError(
                f"{source}: unknown key '{full}'; known keys here: {', '.join(sorted(names))}"
            )
        _check_value(hints[key], value, full, source)


def _check_value(tp, value, full: str, source: str) -> None:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None and type(None) in args:
            return
        tp = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        _check(tp, value, full, source)
    elif origin is list:
        if not isinstance(value, list):
            raise ScenarioError(f"{source}: '{full}' must be a list, got {_quote(value)}")
        for k, v in enumerate(value):
            _check_value(args[0], v, f"{full}[{k}]", source)
    elif origin is dict:
        if not isinstance(value, dict):
            raise ScenarioError(f"{source}: '{full}' must be a mapping, got {_quote(value)}")
    elif tp is float:
        if isinstance(value, bool) or not (isinstance(value, int | float) or _is_number(value)):
            raise ScenarioError(f"{source}: '{full}' must be a number, got {_quote(value)}")
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{source}: '{full}' must be an integer, got {_quote(value)}")
    elif tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{source}: '{full}' must be true or false, got {_quote(value)}")
    elif tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{source}: '{full}' must be a string, got {_quote(value)}")
    else:  # pragma: no cover - a schema type this checker does not know
        raise ScenarioError(f"{source}: '{full}' has unsupported type {_type_name(tp)}")


def _is_number(value) -> bool:
    """PyYAML reads exponent floats without a dot (1e-4) as strings; Drake's loader reads them
    as numbers, so accept them here too."""
    if not isinstance(value, str):
        return False
    try:
        float(value)
    except ValueError:
        return False
    return value.strip().lower() not in ("nan", "inf", "-inf", "+inf", "infinity")


def _no_duplicate_keys(node, source: str, path: str = "", walked: set | None = None) -> None:
    """A mapping that gives a key twice is refused: YAML loaders keep the last one, so the
    first block's settings would silently vanish (a second `mapping:` replacing the first).
    An aliased node is walked once (a recursive alias makes a cycle)."""
    import yaml

    walked = set() if walked is None else walked
    if id(node) in walked:
        return
    walked.add(id(node))
    if isinstance(node, yaml.MappingNode):
        seen: dict = {}
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
            name = f"{path}.{key}" if path else str(key)
            if key is not None:
                if key in seen:
                    raise ScenarioError(
                        f"{source}: {name} is given twice (lines {seen[key] + 1} and "
                        f"{key_node.start_mark.line + 1}); YAML would keep only the last one: "
                        "merge them into one"
                    )
                seen[key] = key_node.start_mark.line
            _no_duplicate_keys(value_node, source, name, walked)
    elif isinstance(node, yaml.SequenceNode):
        for k, item in enumerate(node.value):
            _no_duplicate_keys(item, source, f"{path}[{k}]", walked)


def load_scenario_text(text: str, source: str = "<string>", base_dir: str = "") -> Scenario:
    import yaml  # PyYAML ships with drake's dependencies

    if "\x00" in text:
        raise ScenarioError(f"{source}: not a YAML text file (it holds NUL bytes: binary data?)")
    _expanded_nodes(text, source)
    try:
        _no_duplicate_keys(yaml.compose(text, Loader=yaml.SafeLoader), source)
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        where = str(e).replace('"<unicode string>"', source)
        raise ScenarioError(f"{source}: not valid YAML: {where}") from None
    if data is None:
        raise ScenarioError(
            f"{source}: the scenario is empty; give at least its name and terrain (or '{{}}' for "
            "every default), or a built-in scenario: " + ", ".join(builtin_scenarios())
        )
    _check(Scenario, data, "", source)
    platform = _check_platform(data, source)
    from pydrake.common.yaml import yaml_load_typed

    try:
        scenario = yaml_load_typed(schema=Scenario, data=text)
    except (RuntimeError, ValueError) as e:  # anything our checker let through
        raise ScenarioError(f"{source}: {_clip(str(e))}") from None
    if not scenario.base_dir:
        scenario.base_dir = base_dir
    _platform_defaults(scenario, data, platform)
    _inherit_robot_keys(scenario, data, source)
    validate(scenario, source)
    return scenario


def _check_platform(data: dict, source: str) -> str:
    """robot.platform of the YAML data (hexapod when absent); raises ScenarioError naming the key
    for an unknown platform or another platform's robot.* key."""
    robot = data.get("robot") or {}
    platform = robot.get("platform", "hexapod")
    if platform not in PLATFORMS:
        raise ScenarioError(
            f"{source}: 'robot.platform' must be one of {', '.join(PLATFORMS)}, "
            f"got {_quote(platform)}"
        )
    _check_own_keys(robot, platform, "robot", "this scenario's robot.platform", source)
    return platform


def _check_own_keys(entry: dict, platform: str, where: str, whose: str, source: str) -> None:
    """Raises ScenarioError naming the key when a robot section (robot:, or a robots: entry
    `where`) holds another platform's own key (PLATFORMS' own_key) than its `platform`'s."""
    for other, spec in PLATFORMS.items():
        if other != platform and spec["own_key"] in entry:
            raise ScenarioError(
                f"{source}: key '{where}.{spec['own_key']}' is for the {other} platform only; "
                f"{whose} is {platform}"
            )


def _inherit_robot_keys(s: "Scenario", data: dict, source: str) -> None:
    """A `robots:` entry takes robot:'s platform, start, gait and tracked where it leaves them
    out (a team of the scenario's robot by default); raises ScenarioError for an entry's key of
    another platform than its own."""
    entries = data.get("robots") or []
    for k, (entry, r) in enumerate(zip(entries, s.robots, strict=False)):
        entry = entry if isinstance(entry, dict) else {}
        for key in ("platform", "start", "gait", "tracked"):
            if key not in entry:
                setattr(r, key, copy.deepcopy(getattr(s.robot, key)))
        if r.platform in PLATFORMS:  # else _validate_robots names it
            _check_own_keys(entry, r.platform, f"robots[{k}]", "this robot's platform", source)


# The keys a platform sets where the scenario file leaves them out (section, key); a teammate of
# another platform than robot.platform takes its own platform's values of every one of them
# (robot_scenario in hexdrake.team.robots): the file's values are robot.platform's.
PLATFORM_KEYS = (
    ("localization", "source"),
    ("mapping", "robot_radius"), ("mapping", "visited_radius"), ("mapping", "max_step"),
    ("mapping", "max_slope_deg"), ("mapping", "min_clearance"),
    ("mapping", "max_height_above_robot"), ("mapping", "floor_cut_slope"),
    ("mapping", "noise_model"), ("mapping", "lidar_range_sigma"),
    ("mapping", "lidar_systematic"),
    ("loop_closure", "match_lever"), ("loop_closure", "match_scale_sigma"),
    ("loop_closure", "search_radius"), ("loop_closure", "match_window"),
    ("fusion", "gyro_bias_sigma"), ("fusion", "gravity_sigma"),
    ("follower", "v_max"), ("follower", "w_max"), ("follower", "turn_radius"),
    ("follower", "backoff_speed"), ("follower", "turn_stall_s"), ("follower", "lookahead"),
    ("planning", "observe_radius"),
)  # fmt: skip
# and the ones only the scenario's first platform sets: one map lattice for a team (its robots
# exchange tiles), one plant (its contact step)
LATTICE_KEYS = (("mapping", "resolution"), ("simulation", "time_step"))

# The hexapod under a roof (terrain.ceiling or a generated mine; a team's hexapod in a mine,
# issue 14): its D435 sees the roof ahead, which a highest-point map draws as a wall. The
# PhantomX stands about 0.2 m tall with its camera: clearance 0.30 m, points 1.0 m above its
# base ignored (ETH elevation_mapping's ignore_points_above), the floor cut the tracked
# robot's. Without a roof nothing changes.
HEXAPOD_ROOF = {"min_clearance": 0.30, "max_height_above_robot": 1.0, "floor_cut_slope": 0.05}


def _sections(s: "Scenario") -> dict:
    return {
        "localization": s.localization, "mapping": s.mapping, "follower": s.follower,
        "planning": s.planning, "simulation": s.simulation,
        "loop_closure": s.localization.loop_closure, "fusion": s.localization.fusion,
    }  # fmt: skip


def _given_keys(data: dict) -> set:
    """The (section, key) pairs of PLATFORM_KEYS and LATTICE_KEYS the YAML data sets."""
    loc = data.get("localization") or {}
    given = {
        "localization": loc, "mapping": data.get("mapping") or {},
        "follower": data.get("follower") or {}, "planning": data.get("planning") or {},
        "simulation": data.get("simulation") or {},
        "loop_closure": loc.get("loop_closure") or {}, "fusion": loc.get("fusion") or {},
    }  # fmt: skip
    return {(sec, k) for sec, k in (*PLATFORM_KEYS, *LATTICE_KEYS) if k in given[sec]}


def platform_values(s: "Scenario", platform: str) -> dict:
    """(section, key) -> the value `platform` gives each of PLATFORM_KEYS and LATTICE_KEYS in
    scenario s (the hexapod's are the schema's defaults, or HEXAPOD_ROOF's under a roof)."""
    if platform == "hexapod":
        out = {}
        fresh = Scenario()
        for sec, obj in _sections(fresh).items():
            for s_, k in (*PLATFORM_KEYS, *LATTICE_KEYS):
                if s_ == sec:
                    out[(sec, k)] = getattr(obj, k)
        if s.terrain.ceiling or s.terrain.kind == "mine":
            out.update({("mapping", k): v for k, v in HEXAPOD_ROOF.items()})
        return out
    t = s.robot.tracked
    radius = t.footprint_radius()
    return {
        ("localization", "source"): PLATFORMS[platform]["sources"][0],
        # its footprint (half-width + margin, the rule the metrics use too), map resolution
        # (thesis Fig. 37: 15 cm), g_max and slope limit (what it climbs)
        ("mapping", "robot_radius"): radius,
        ("mapping", "visited_radius"): radius,
        ("mapping", "resolution"): t.map_resolution,
        ("mapping", "max_step"): t.max_step,
        ("mapping", "max_slope_deg"): t.max_slope_deg,
        # roofs: its height plus a margin (issue 12)
        ("mapping", "min_clearance"): t.height + t.clearance_margin,
        ("mapping", "max_height_above_robot"): t.max_height_above_robot,
        ("mapping", "floor_cut_slope"): t.floor_cut_slope,
        # its LMS151's range errors, not the D435's depth model
        ("mapping", "noise_model"): "lidar",
        ("mapping", "lidar_range_sigma"): t.lidar.range_sigma,
        ("mapping", "lidar_systematic"): t.lidar.systematic_error,
        ("simulation", "time_step"): t.time_step,
        # The scan matching learns a scale error over its lever for the T265's odometry; a
        # LIDAR's ranges are metric and its odometry has none to learn: the filter before (on
        # the basement, kinematic, the lever and the scale took the map from 1.81 to 4.84 cm;
        # docs/slam.md)
        ("loop_closure", "match_lever"): False,
        ("loop_closure", "match_scale_sigma"): 0.0,
        # the closure search and the matching window it was measured with, kept (the
        # hexapod's wider ones were chosen on the T265's corridors and not re-measured on the
        # LIDAR's worlds)
        ("loop_closure", "search_radius"): 1.0,
        ("loop_closure", "match_window"): 6.0,
        # the prior its IMU's bias calls for: the turn-on bias the IMU model draws, at least
        # the platform's floor for the walk over a mission (skid_steer.py)
        ("fusion", "gyro_bias_sigma"): max(t.gyro_bias_sigma,
                                           float(s.sensors.imu.gyro_bias_initial)),
        # the mean of the accelerometer's samples between corrections weighed as such
        # (its odometry.gravity_average)
        ("fusion", "gravity_sigma"): t.gravity_sigma,
        ("follower", "v_max"): t.cruise_speed,
        ("follower", "w_max"): t.cruise_turn_rate,
        # turns in place only where its circle is free
        ("follower", "turn_radius"): t.turning_radius(),
        # tracks reverse as fast as they go forward
        ("follower", "backoff_speed"): t.backoff_speed,
        # a track wedged on a rail backs off and turns again
        ("follower", "turn_stall_s"): t.turn_stall_s,
        # it slides when it turns: steer at a carrot
        ("follower", "lookahead"): t.follow_lookahead,
        # its LIDAR sees far
        ("planning", "observe_radius"): t.observe_radius,
    }  # fmt: skip


def apply_platform(s: "Scenario", platform: str, given=frozenset(), lattice: bool = True) -> None:
    """Sets in s (in place) `platform`'s values (platform_values) of the keys not in `given`;
    lattice=False leaves LATTICE_KEYS as they are (a teammate: the team's lattice and plant).
    A scenario's own robot.platform gets its values where the file leaves a key out."""
    sections = _sections(s)
    for (sec, k), v in platform_values(s, platform).items():
        if (sec, k) in given or (not lattice and (sec, k) in LATTICE_KEYS):
            continue
        setattr(sections[sec], k, v)


def _platform_defaults(s: Scenario, data: dict, platform: str) -> None:
    """The platform's own defaults where the file leaves a key out (platform_values)."""
    given = _given_keys(data)
    if ("mapping", "noise_model") in given:  # the lidar error keys go with the file's model
        given |= {("mapping", "lidar_range_sigma"), ("mapping", "lidar_systematic")}
    if (
        platform != "hexapod"
        and ("mapping", "robot_radius") in given
        and ("mapping", "visited_radius") not in given
    ):  # the frontier rule's radius is the footprint the file gives
        given.add(("mapping", "visited_radius"))
        s.mapping.visited_radius = s.mapping.robot_radius
    apply_platform(s, platform, given)


def _clip(text: str, limit: int = 4 * QUOTE_CHARS) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def validate(s: Scenario, source: str) -> None:
    """Semantic checks that types alone cannot express."""
    if len(s.robot.start) != 3 or not all(math.isfinite(v) for v in s.robot.start):
        raise ScenarioError(
            f"{source}: 'robot.start' must be three finite numbers [x m, y m, yaw rad], got "
            f"{_quote(s.robot.start)}"
        )
    from hexdrake.localization.params import IMU_SAMPLING

    if s.sensors.imu.sampling not in IMU_SAMPLING:
        raise ScenarioError(
            f"{source}: 'sensors.imu.sampling' must be one of {', '.join(IMU_SAMPLING)}, "
            f"got {_quote(s.sensors.imu.sampling)}"
        )
    if s.simulation.fidelity not in ("dynamic", "kinematic"):
        raise ScenarioError(
            f"{source}: 'simulation.fidelity' must be dynamic or kinematic, "
            f"got {_quote(s.simulation.fidelity)}"
        )
    if s.robot.platform not in PLATFORMS:
        raise ScenarioError(
            f"{source}: 'robot.platform' must be one of {', '.join(PLATFORMS)}, "
            f"got {_quote(s.robot.platform)}"
        )
    sources = PLATFORMS[s.robot.platform]["sources"]
    if s.localization.source not in sources:
        raise ScenarioError(
            f"{source}: 'localization.source' must be {', '.join(sorted(sources))} for the "
            f"{s.robot.platform} platform, got {_quote(s.localization.source)}"
        )
    if s.robot.platform == "tracked":
        try:
            s.robot.tracked.validate()
        except ValueError as e:
            raise ScenarioError(f"{source}: 'robot.tracked': {e}") from e
        if s.mapping.robot_radius < s.robot.tracked.width / 2:
            raise ScenarioError(
                f"{source}: 'mapping.robot_radius' {s.mapping.robot_radius} m is less than the "
                f"tracked robot's half-width {s.robot.tracked.width / 2} m"
            )
    if len(s.terrain.origin) != 2:
        raise ScenarioError(
            f"{source}: 'terrain.origin' must be [x, y], got {_quote(s.terrain.origin)}"
        )
    if s.terrain.heightfield:
        hf = Path(s.terrain.heightfield)
        if not hf.is_absolute():
            hf = Path(s.base_dir) / hf
        if not hf.is_file():
            raise ScenarioError(f"{source}: 'terrain.heightfield' file not found: {hf}")
    if not (math.isfinite(s.time_limit_s) and s.time_limit_s > 0):
        raise ScenarioError(
            f"{source}: 'time_limit_s' must be a positive, finite number of simulated seconds, "
            f"got {s.time_limit_s}"
        )
    _validate_faults(s.faults, source)
    from hexdrake.mapping.params import validate_params

    try:
        validate_params(s.mapping)
    except ValueError as e:
        raise ScenarioError(f"{source}: 'mapping': {e}") from e
    from hexdrake.messages import valid_robot_name

    try:
        valid_robot_name(s.robot.name)
        s.sharing.validate()
        s.multi.validate()
        s.follower.validate()
        s.planning.validate()
    except ValueError as e:
        raise ScenarioError(f"{source}: {e}") from e
    _validate_robots(s, source)


def _validate_robots(s: Scenario, source: str) -> None:
    """The `robots:` entries (issue 14): each a valid start and name, the names distinct."""
    from hexdrake.messages import valid_robot_name

    names = set()
    for k, r in enumerate(s.robots):
        where = f"{source}: 'robots[{k}]"
        if len(r.start) != 3 or not all(math.isfinite(v) for v in r.start):
            raise ScenarioError(f"{where}.start' must be three finite numbers [x m, y m, yaw "
                                f"rad], got {_quote(r.start)}")  # fmt: skip
        if r.platform not in PLATFORMS:
            raise ScenarioError(f"{where}.platform' must be one of {', '.join(PLATFORMS)}, "
                                f"got {_quote(r.platform)}")  # fmt: skip
        if r.platform == "tracked":  # its own tracked section, as robot.tracked's
            try:
                r.tracked.validate()
            except ValueError as e:
                raise ScenarioError(f"{where}.tracked': {e}") from e
            # a teammate of robot.platform keeps the file's footprint; another platform's
            # takes its own (apply_platform)
            radius = (s.mapping.robot_radius if r.platform == s.robot.platform
                      else r.tracked.footprint_radius())  # fmt: skip
            if radius < r.tracked.width / 2:
                raise ScenarioError(
                    f"{where}.tracked.width' {r.tracked.width} m: its half-width is more than "
                    f"mapping.robot_radius {radius} m"
                )
        try:
            valid_robot_name(r.name)
        except ValueError as e:
            raise ScenarioError(f"{where}.name': {e}") from e
        if r.name in names:
            raise ScenarioError(f"{where}.name' {_quote(r.name)} is given twice")
        names.add(r.name)


def _validate_faults(f: FaultsConfig, source: str) -> None:
    for name in FAULT_WINDOWS:
        w = getattr(f, name)
        if w and not (len(w) == 2 and all(math.isfinite(v) for v in w) and 0.0 <= w[0] < w[1]):
            raise ScenarioError(
                f"{source}: 'faults.{name}' must be a window [t0, t1] of simulated seconds "
                f"with 0 <= t0 < t1 (or [] for none), got {_quote(w)}"
            )
    r = f.stage_raises
    if r is not None and not (r.stage and math.isfinite(r.at_s) and r.at_s >= 0.0):
        raise ScenarioError(
            f"{source}: 'faults.stage_raises' needs a stage (a system of the diagram by name, "
            f"e.g. path_follower) and at_s >= 0 s, got stage {_quote(r.stage)}, at_s {r.at_s}"
        )


def apply_seed(s: Scenario, seed: int) -> None:
    """`--seed S` (explore, batch): every sensor's noise seed becomes 1000 S + k (IMU, GNSS,
    tracking camera, reference; the tracked robot's LIDAR and its tracks' odometry, of
    `robot:` and of every `robots:` entry), so one number reseeds all the noise of a run.
    (Before 2026-12-18 the tracked robot's LIDAR and tracks kept their scenario seeds.)"""
    sensors = s.sensors
    for k, sensor in enumerate((sensors.imu, sensors.gnss, sensors.tracking, sensors.reference)):
        sensor.seed = 1000 * seed + k
    for robot in (s.robot, *s.robots):
        robot.tracked.lidar.seed = 1000 * seed + 4
        robot.tracked.odometry.seed = 1000 * seed + 5


def builtin_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str) -> Scenario:
    """Loads a built-in scenario by name (hexdrake/models/scenarios/NAME.yaml) or a YAML file by path."""
    path = Path(name_or_path)
    # a bare name is a built-in scenario unless such a file exists (a folder of that name, e.g.
    # a previous run's --out, does not hide the built-in)
    if not path.suffix and not path.is_file():
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ScenarioError(
                f"no scenario named '{name_or_path}'; built in: {', '.join(builtin_scenarios())}"
            )
    if not path.is_file():
        raise ScenarioError(f"scenario file not found: {path}")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(
            f"{path}: not a YAML text file (byte {e.start} is not UTF-8: binary data?)"
        ) from None
    except OSError as e:
        raise ScenarioError(f"{path}: cannot be read ({e.strerror})") from None
    return load_scenario_text(text, source=str(path), base_dir=str(path.resolve().parent))


def scenario_as_run_yaml(scenario, fidelity: str, source: str) -> str:
    """The scenario with the run's overrides applied (fidelity, localization source, any --seed),
    paths made absolute, as YAML that `hexdrake explore --scenario FILE` loads again."""
    s = dataclasses.replace(
        scenario,
        simulation=dataclasses.replace(scenario.simulation, fidelity=fidelity),
        localization=dataclasses.replace(scenario.localization, source=source),
        base_dir="",
    )
    if scenario.terrain.heightfield:
        hf = Path(scenario.terrain.heightfield)
        hf = str((hf if hf.is_absolute() else Path(scenario.base_dir or ".") / hf).resolve())
        s.terrain = dataclasses.replace(scenario.terrain, heightfield=hf)
    from pydrake.common.yaml import yaml_dump_typed

    header = f"# {s.name} as run (fidelity {fidelity}, localization {source})\n"
    # the other platforms' own keys too: the loader refuses them beside this platform
    platform = getattr(s.robot, "platform", "hexapod")
    other = {f"robot.{p['own_key']}" for name, p in PLATFORMS.items() if name != platform}
    # a single robot's file stays as it was before teams (issue 14)
    other |= {"robots"} if not s.robots else set()
    other |= {"multi"} if s.multi == MultiConfig() else set()
    text = _drop_removed_keys(yaml_dump_typed(s), set(REMOVED_KEYS) | other)
    return header + _drop_entry_platform_keys(text)


def _drop_entry_platform_keys(text: str) -> str:
    """Drops from the block-style YAML of a scenario each `robots:` entry's keys of another
    platform than the entry's own (the loader refuses them; the dump writes every field)."""
    own_keys = {spec["own_key"]: name for name, spec in PLATFORMS.items()}
    out, in_robots, platform, skipping = [], False, None, False
    for line in text.splitlines(keepends=True):
        if line.strip() and not line.startswith((" ", "-")):
            in_robots = line.startswith("robots:")
            skipping = False
        elif in_robots:
            if line.startswith("- "):  # a new entry
                platform, skipping = None, False
            body = line[2:]
            key = body.split(":", 1)[0].strip() if ":" in body else ""
            if not body.startswith(" ") or line.startswith("- "):  # an entry's own key
                skipping = False
                if key == "platform":
                    platform = body.split(":", 1)[1].strip()
                elif key in own_keys and platform is not None and own_keys[key] != platform:
                    skipping = True
            if skipping:
                continue
        out.append(line)
    return "".join(out)


def _drop_removed_keys(text: str, drop=None) -> str:
    """Drops from block-style YAML the keys the scenario loader refuses (REMOVED_KEYS, or the
    dotted keys `drop`) though the schema still dumps them, with anything nested under them."""
    drop = set(REMOVED_KEYS) if drop is None else drop
    out, path, skip_deeper = [], [], None
    for line in text.splitlines():
        stripped = line.lstrip(" ")
        indent = len(line) - len(stripped)
        if skip_deeper is not None and (indent > skip_deeper or not stripped):
            continue
        skip_deeper = None
        key = (
            stripped.split(":", 1)[0] if ":" in stripped and not stripped.startswith("-") else None
        )
        if key is not None:
            depth = indent // 2
            path = path[:depth] + [key]
            if ".".join(path) in drop:
                skip_deeper = indent
                continue
        out.append(line)
    return "\n".join(out) + "\n"
