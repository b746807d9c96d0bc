"""Running the thesis's localization experiment (5.4, Table 6): the trial diagram of
hexdrake.diagrams.localization_trial is simulated and every source's estimate, the reference
and the truth are recorded from their ports as the TUM trajectories of the trial.
"""

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.localization_trial import (
    TRIAL_SOURCES,
    TrailParams,
    build_localization_trial,
)
from hexdrake.localization.trajectory import Trajectory
from hexdrake.scenarios import Scenario
from hexdrake.systems.localization_system import UPDATE_OFFSET
from hexdrake.systems.reference_localization import pose_to_pq


@dataclass
class TrialRun:
    """What one trial recorded: TUM-ready trajectories and timing."""

    reference: Trajectory
    truth: Trajectory
    estimates: dict = field(default_factory=dict)  # source -> Trajectory
    vo_frame_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vo_frames: int = 0
    vo_lost_frames: int = 0
    sim_time: float = 0.0  # s simulated
    wall_time: float = 0.0  # s


class _Recorder:
    def __init__(self):
        self.rows: list[np.ndarray] = []
        self.last = -np.inf

    def add(self, t: float, X) -> None:
        if t > self.last + 1e-9:
            p, q = pose_to_pq(X)
            self.rows.append(np.r_[t, p, q])
            self.last = t

    def trajectory(self) -> Trajectory:
        if not self.rows:
            return Trajectory.empty()
        a = np.array(self.rows)
        return Trajectory(a[:, 0], a[:, 1:4], a[:, 4:8])


def run_localization_trial(scenario: Scenario, n_trails: int, trail: TrailParams | None = None,
                           progress=None, meshcat=None) -> TrialRun:  # fmt: skip
    """Builds and simulates one trial; `progress(t, duration)` is called about once a second."""
    trail = trail or TrailParams()
    wall0 = time.perf_counter()
    diagram, h = build_localization_trial(scenario, n_trails, trail, meshcat)
    sensors, locs = h["sensors"], h["locs"]
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    sim.Initialize()

    def ctx_of(sys):
        return sys.GetMyContextFromRoot(ctx)

    rec = {k: _Recorder() for k in ("reference", "truth", *TRIAL_SOURCES)}
    dt = 1.0 / 60.0  # lcm of the 20 Hz reference and 15 Hz odometry; tracking logged at 30 Hz
    n = int(np.ceil(h["duration"] / dt))
    vo_sys = sensors.vo
    vo_frames = vo_lost = 0
    last_vo = -1.0
    pending = None  # odometry frame whose fused estimate is still to be logged
    for k in range(1, n + 1):
        t = k * dt
        # past the sensors' updates at t and the fusion's just after: outputs are those of t
        sim.AdvanceTo(t + 2 * UPDATE_OFFSET)
        rc = ctx_of(sensors.reference)
        t_ref = sensors.reference.GetOutputPort("reference_stamp").Eval(rc)[0]
        rec["reference"].add(t_ref, sensors.reference.GetOutputPort("X_WB_reference").Eval(rc))
        tc = ctx_of(sensors.true_pose)
        if k % 2 == 0:
            rec["truth"].add(t, sensors.true_pose.GetOutputPort("X_WB_true").Eval(tc))
            lc = ctx_of(locs["tracking"])
            rec["tracking"].add(t, locs["tracking"].GetOutputPort("pose_estimate").Eval(lc))
        fused = locs["vo_fused"]
        fc = ctx_of(fused)
        t_fused = fused.GetOutputPort("estimate_time").Eval(fc)[0]
        if pending is not None and t_fused >= pending:  # the fusion has taken that frame in
            rec["vo_fused"].add(t_fused, fused.GetOutputPort("pose_estimate").Eval(fc))
            pending = None
        vc = ctx_of(vo_sys)
        t_vo = vo_sys.GetOutputPort("vo_stamp").Eval(vc)[0]
        if t_vo > last_vo:
            last_vo = pending = t_vo
            vo_frames += 1
            if vo_sys.GetOutputPort("vo_tracked").Eval(vc)[0] > 0.5:
                rec["vo"].add(t_vo, vo_sys.GetOutputPort("X_WB_vo").Eval(vc))
            else:
                vo_lost += 1
        if progress is not None and k % 60 == 0:
            progress(t, h["duration"])
    if progress is not None:  # the end reached
        progress(max(float(sim.get_context().get_time()), h["duration"]), h["duration"])
    return TrialRun(
        reference=rec["reference"].trajectory(),
        truth=rec["truth"].trajectory(),
        estimates={s: rec[s].trajectory() for s in TRIAL_SOURCES},
        vo_frame_ms=np.array(vo_sys.frame_ms),
        vo_frames=vo_frames,
        vo_lost_frames=vo_lost,
        sim_time=float(sim.get_context().get_time()),
        wall_time=time.perf_counter() - wall0,
    )
