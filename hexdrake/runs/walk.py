"""A walk under a constant velocity command, sampled for its figures (thesis 5.3): the loop behind
`hexdrake walk` and `hexdrake bench walk`. The walking diagram is built by
hexdrake.diagrams.hexapod.build_walk.
"""

import time

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.math import RollPitchYaw
from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.hexapod import HexapodStation, build_walk
from hexdrake.locomotion.geometry import PHANTOMX
from hexdrake.locomotion.walk_metrics import WalkSamples, walk_metrics
from hexdrake.scenarios import Scenario


def body_underside_B(nx: int = 7, ny: int = 4) -> np.ndarray:
    """(nx * ny, 3) points on the underside of the body plates, in B (clearance probes)."""
    sx, sy, sz = PHANTOMX.body_size
    gx, gy = np.meshgrid(np.linspace(-sx / 2, sx / 2, nx), np.linspace(-sy / 2, sy / 2, ny))
    return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, -sz / 2)])


def _body_in_contact(station: HexapodStation, plant_context) -> bool:
    results = station.plant.get_contact_results_output_port().Eval(plant_context)
    ids = set(station.body_geometries)
    for k in range(results.num_hydroelastic_contacts()):
        surface = results.hydroelastic_contact_info(k).contact_surface()
        if surface.id_M() in ids or surface.id_N() in ids:
            return True
    for k in range(results.num_point_pair_contacts()):
        pair = results.point_pair_contact_info(k).point_pair()
        if pair.id_A in ids or pair.id_B in ids:
            return True
    return False


def simulate_walk(
    scenario: Scenario,
    v_cmd,
    duration: float,
    *,
    meshcat: Meshcat | None = None,
    record: bool = False,
    sample_period: float = 0.05,
) -> tuple[dict, HexapodStation]:
    """Walks under a constant command for `duration` s of simulated time; returns the figures
    of walk_metrics plus wall_time_s and real_time_factor, and the station.

    With a meshcat and record=True the run is recorded into the Meshcat animation (publish it
    and save `meshcat.StaticHtml()` for a self-contained replay).
    """
    if not duration > 0:
        raise ValueError(f"walk duration must be positive (s), got {duration}")
    diagram, station = build_walk(scenario, v_cmd, meshcat)
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(scenario.simulation.realtime_rate)
    context = simulator.get_mutable_context()
    plant_context = station.plant.GetMyContextFromRoot(context)
    if record and station.visualizer is not None:
        station.visualizer.StartRecording()
    probes_B = body_underside_B()
    rows: list[tuple] = []

    def sample() -> None:
        X_WB = station.plant.EvalBodyPoseInWorld(plant_context, station.body)
        p_W = (X_WB.rotation().matrix() @ probes_B.T).T + X_WB.translation()
        clearance = float(np.min(p_W[:, 2] - station.terrain_height(p_W[:, 0], p_W[:, 1])))
        rpy = RollPitchYaw(X_WB.rotation()).vector()
        contact = _body_in_contact(station, plant_context)
        rows.append((context.get_time(), X_WB.translation().copy(), rpy, clearance, contact))

    wall0 = time.perf_counter()
    simulator.Initialize()
    sample()
    n = max(1, int(np.ceil(duration / sample_period - 1e-9)))
    for k in range(1, n + 1):
        simulator.AdvanceTo(min(duration, k * sample_period))
        sample()
    wall = time.perf_counter() - wall0
    if record and station.visualizer is not None:
        station.visualizer.StopRecording()
        station.visualizer.PublishRecording()
    samples = WalkSamples(
        t=np.array([r[0] for r in rows]),
        p_WB=np.array([r[1] for r in rows]),
        rpy=np.array([r[2] for r in rows]),
        clearance=np.array([r[3] for r in rows]),
        body_contact=np.array([r[4] for r in rows], dtype=bool),
    )
    metrics = walk_metrics(samples)
    metrics["wall_time_s"] = wall
    metrics["real_time_factor"] = metrics["sim_time_s"] / wall if wall > 0 else float("inf")
    return metrics, station
