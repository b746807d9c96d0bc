"""The terrain section of a scenario: a generated terrain kind or a heightfield file, with the
parameters of each generator (thesis 5.4-5.5 worlds) and of the mesh export."""

from dataclasses import dataclass, field


@dataclass
class MeshParams:
    """Mesh export (hexdrake/terrain/mesh.py): collision tiles and the render textures."""

    tile_size: float = 2.0  # m, side of one collision mesh tile
    texture_px: int = 1024  # texels per side of each surface texture
    texture_period: float = 4.096  # m covered by one texture image (4 mm per texel)


@dataclass
class BlocksParams:
    """The lab trail of thesis 5.4 (Fig. 30b): irregular wooden blocks on a flat floor."""

    height_min: float = 0.01  # m, lowest block top above the floor
    height_max: float = 0.06  # m, highest block top above the floor
    size_min: float = 0.08  # m, shortest block side
    size_max: float = 0.25  # m, longest block side
    coverage: float = 0.5  # fraction of the trail area covered by blocks
    margin: float = 0.5  # m, flat floor left along the terrain border


@dataclass
class CorridorParams:
    """Indoor corridors (thesis 5.5.1, Fig. 31, 39): a maze of corridors between walls, with
    obstacles standing against the walls and narrowings."""

    width: float = 1.6  # m, corridor width between walls
    pitch: float = 2.4  # m, spacing of corridor centrelines (maze cell size)
    loop_fraction: float = 0.2  # extra connections beyond the spanning tree (loops)
    obstacles_per_m: float = 0.15  # obstacles per metre of corridor
    obstacle_size: list[float] = field(default_factory=lambda: [0.2, 0.5])  # m, side range
    obstacle_height: list[float] = field(default_factory=lambda: [0.15, 0.45])  # m, range
    min_passage: float = 0.85  # m, free width every obstacle leaves (thesis 5.6: < 90 cm)
    # pairs of obstacles, one on each wall of a corridor piece, that leave exactly min_passage
    # (the thesis's 5.6 narrowing): drawn after the random ones from a stream of their own, so
    # 0 leaves a seed's maze as it was
    narrowings: int = 0


@dataclass
class ChimneyParams:
    """Concrete panels near a chimney (thesis 5.5.2, Fig. 32): mostly flat slabs, joints, cracks,
    and misaligned panel edges, some of them too high to step over."""

    panel_size: float = 2.0  # m, side of a concrete panel
    joint_width: float = 0.025  # m, gap between panels
    joint_depth: float = 0.02  # m
    offset_std: float = 0.008  # m, standard deviation of the panel height misalignment
    step_fraction: float = 0.12  # fraction of panels misaligned by a step in step_height
    step_height: list[float] = field(default_factory=lambda: [0.09, 0.15])  # m, untraversable
    cracks_per_panel: float = 0.6  # mean number of cracks through a panel
    crack_width: float = 0.025  # m
    crack_depth: float = 0.03  # m
    crack_shift: float = 0.02  # m, height misalignment across a crack (max, uniform)
    crack_step_fraction: float = 0.15  # fraction of cracks misaligned by a step in step_height
    chimney_radius: float = 0.6  # m, the chimney's base (0 = none)
    chimney_height: float = 2.0  # m


@dataclass
class YardParams:
    """A grass yard with a wooden structure in the middle (thesis 5.5.3, Fig. 33-34)."""

    amplitude: float = 0.03  # m, standard deviation of the grass unevenness
    wavelength: float = 0.8  # m, typical bump size of the unevenness
    tufts: float = 0.006  # m, standard deviation of the small-scale grass roughness
    tuft_size: float = 0.1  # m, correlation length of the small-scale roughness
    quantum: float = 0.01  # m, grass heights are rounded to this step (fewer mesh triangles)
    structure_size: list[float] = field(default_factory=lambda: [2.0, 1.4])  # m, wooden deck
    structure_height: float = 0.35  # m, deck top above the grass
    rocks_per_m2: float = 0.02  # stones lying in the grass
    rock_size: list[float] = field(default_factory=lambda: [0.15, 0.4])  # m


@dataclass
class TunnelParams:
    """A winding mine tunnel with side drifts (thesis 5.6, DARPA SubT Edgar Mine)."""

    width: list[float] = field(default_factory=lambda: [1.6, 2.6])  # m, range along the tunnel
    segment: float = 1.5  # m, length of one straight piece of the centreline
    area_fraction: float = 0.35  # main tunnel length ~ this fraction of the area / mean width
    turn_std: float = 0.35  # rad, heading change between pieces
    drifts: int = 2  # side branches
    roughness: float = 0.012  # m, standard deviation of the rough floor
    roughness_size: float = 0.3  # m, correlation length of the floor roughness
    quantum: float = 0.01  # m, floor heights are rounded to this step (fewer mesh triangles)
    rubble_per_m2: float = 0.04  # rocks on the floor
    rubble_size: list[float] = field(default_factory=lambda: [0.1, 0.35])  # m


@dataclass
class MineParams:
    """A room-and-pillar mine with a roof (issue 12, thesis 5.6: the SubT STIX mine): a main
    drift along x with rails, parallel side drifts, crosscuts joining them, rubble, a rough floor
    and a roof 2-3 m above it. Rock (wall_height) everywhere else."""

    main_width: float = 3.0  # m
    drift_width: list[float] = field(default_factory=lambda: [2.0, 2.6])  # m, side drifts
    crosscut_width: list[float] = field(default_factory=lambda: [1.8, 2.4])  # m
    drift_spacing: float = 10.0  # m between the main and the side drifts' centre lines
    crosscut_spacing: float = 12.0  # m between crosscuts (each placed within +-20 %)
    crosscut_probability: float = 0.8  # a crosscut between two drifts at each place
    wall_jitter: float = 0.25  # m, the drifts' walls wander by up to this
    roof: list[float] = field(default_factory=lambda: [2.0, 3.0])  # m above the floor
    floor_slope: float = 0.02  # rise per m along x
    roughness: float = 0.02  # m, standard deviation of the rough floor
    roughness_size: float = 0.5  # m, its correlation length
    quantum: float = 0.01  # m, floor heights rounded to this step
    rubble_per_m2: float = 0.02  # piles in the drifts
    # A pile of broken rock is a cone whose flanks stand at its angle of repose (35-45 deg for
    # angular rock); it is as wide as its height and flank angle make it (0.3-1.4 m across at
    # the defaults). Steeper than the tracked robot climbs (30 deg; a 15 cm cell of a 40 deg
    # flank rises 13 cm > g_max 10 cm): plainly untraversable, not a hump at the rules' limits.
    rubble_height: list[float] = field(default_factory=lambda: [0.15, 0.6])  # m
    rubble_slope_deg: list[float] = field(default_factory=lambda: [40.0, 45.0])  # deg, flanks
    rails: bool = True  # along the main drift
    rail_height: float = 0.05  # m (the tracked robot's g_max is 0.10 m)
    rail_gauge: float = 0.6  # m


@dataclass
class RampParams:
    """A smooth ramp rising along +x between a flat approach and a plateau (slope tests: what
    the gait holds, what the map's slope filter refuses)."""

    slope_deg: float = 15.0  # deg, inclination of the ramp
    approach: float = 1.5  # m, flat ground before the ramp's foot (x from the terrain corner)
    height: float = 0.5  # m, rise from the approach to the plateau
    walls: bool = True  # border wall around the terrain (a closed world for exploration)


@dataclass
class TerrainConfig:
    # flat | blocks | corridor | chimney | yard | tunnel | ramp | mine, or empty when `heightfield` is
    # given
    kind: str = "flat"
    heightfield: str = ""  # .npy of heights [i, j] in m; relative to the scenario file's folder
    # .npy of the roof's underside [i, j] in m on the heightfield's lattice (NaN: open sky), or
    # empty (issue 12: mines have roofs); relative to the scenario file's folder
    ceiling: str = ""
    resolution: float = 0.025  # m per heightfield sample
    origin: list[float] = field(default_factory=lambda: [0.0, 0.0])  # world (x, y) of sample [0, 0]
    size: list[float] = field(default_factory=lambda: [6.0, 6.0])  # m, generated terrain extent
    seed: int = 0  # generator seed
    file_surface: str = "rock"  # surface kind (texture) of a heightfield file's samples
    wall_height: float = 0.8  # m, walls and the border wall around closed worlds
    start_clear: float = 0.6  # m, radius kept free of obstacles around the start hint
    border_wall: float = 0.15  # m, thickness of the border wall (corridor/chimney/yard/tunnel)
    height_quantum: float = 0.0  # m, round generated heights to this step (0 = exact); merges
    # flat regions of smooth terrains into fewer mesh triangles
    friction: float = 0.8  # Coulomb friction of the terrain (static = dynamic)
    mesh: MeshParams = field(default_factory=MeshParams)
    blocks: BlocksParams = field(default_factory=BlocksParams)
    corridor: CorridorParams = field(default_factory=CorridorParams)
    chimney: ChimneyParams = field(default_factory=ChimneyParams)
    yard: YardParams = field(default_factory=YardParams)
    tunnel: TunnelParams = field(default_factory=TunnelParams)
    mine: MineParams = field(default_factory=MineParams)
    ramp: RampParams = field(default_factory=RampParams)
