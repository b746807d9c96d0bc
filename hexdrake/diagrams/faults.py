"""Fault injection into a wired exploration diagram (the scenario's `faults:` section,
docs/faults.md): FaultGates between a sensor's output and its consumers, and a stage that raises.

`inject_faults` runs on the DiagramBuilder after every stage is connected and before the
diagram is built: it finds the sensors by their system names, re-routes each of their
connections through a gate, and returns what it injected (metrics.json `faults`).
"""

import numpy as np
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U, RgbdSensor

from hexdrake.scenarios import FaultsConfig
from hexdrake.systems.fault_gate import FaultGate

# What each fault does, for metrics.json and docs/faults.md.
DESCRIPTIONS = {
    "depth_no_frames": "the depth camera delivers no frames (an empty image)",
    "depth_nan": "every pixel of the depth frames is NaN",
    "tracking_lost": "the tracking camera loses track (its pose and stamp freeze)",
    "vo_lost": "the visual odometry loses track (its colour frames are black, featureless)",
    "imu_stopped": "the IMU stops (its rates, accelerations and stamp freeze)",
    "stage_raises": "a stage raises an exception",
}


class InjectedFault(RuntimeError):
    """The exception a stage raises when the scenario's faults.stage_raises says so."""


def inject_faults(builder, faults: FaultsConfig, sensors, prefixes=("",)) -> list[dict]:
    """Inserts the gates and the raising event of `faults` into `builder` (not yet built).
    `sensors` is the scenario's SensorsConfig (rates, image size); `prefixes` the robots' name
    prefixes (a team's "<robot>/": every robot gets the faults). Returns one record per fault:
    {fault, what, window | at_s, systems (the consumers or the stage)}. Raises ValueError naming
    the fault when the diagram has no such sensor or stage."""
    systems = {s.get_name(): s for s in builder.GetSystems()}
    done = []

    def record(name, consumers, **when):
        done.append({"fault": name, "what": DESCRIPTIONS[name], **when, "systems": consumers})

    cameras = [s for s in systems.values() if isinstance(s, RgbdSensor)]
    for name, replacement in (("depth_no_frames", ImageDepth32F()),
                              ("depth_nan", None)):  # fmt: skip
        window = getattr(faults, name)
        if not window:
            continue
        if not cameras:
            raise ValueError(f"faults.{name}: this diagram has no depth camera")
        if replacement is None:
            replacement = ImageDepth32F(sensors.rgbd_width, sensors.rgbd_height)
            replacement.mutable_data[:] = np.nan
        consumers = []
        for cam in cameras:
            consumers += _interpose(
                builder, cam.depth_image_32F_output_port(),
                lambda port, r=replacement, w=window: FaultGate(
                    port.Allocate(), w, "replace", replacement=r
                ),
                f"fault_{name}_{cam.get_name()}",
            )  # fmt: skip
        record(name, consumers, window=list(window))

    if faults.vo_lost:
        vos = [(x, systems[x + "visual_odometry"]) for x in prefixes
               if x + "visual_odometry" in systems]  # fmt: skip
        if not vos:
            raise ValueError(
                "faults.vo_lost: this run has no visual odometry (localization source vo or "
                "vo_fused has one)"
            )
        black = ImageRgba8U(sensors.rgbd_width, sensors.rgbd_height)
        black.mutable_data[:] = 0
        black.mutable_data[..., 3] = 255
        consumers = []
        for x, vo in vos:
            src = _source_of(builder, vo.GetInputPort("color_image"))
            consumers += _interpose(
                builder, src,
                lambda port: FaultGate(port.Allocate(), faults.vo_lost, "replace",
                                       replacement=black),
                f"{x}fault_vo_lost", only={vo},
            )  # fmt: skip
        record("vo_lost", consumers, window=list(faults.vo_lost))

    for name, system, ports, rate in (
        ("tracking_lost", "tracking_camera", ("X_WB_tracking", "tracking_stamp"),
         sensors.tracking.rate_hz),
        ("imu_stopped", "imu", ("angular_velocity", "linear_acceleration", "imu_stamp"),
         sensors.imu.rate_hz),
    ):  # fmt: skip
        window = getattr(faults, name)
        if not window:
            continue
        found = [(x, systems[x + system]) for x in prefixes if x + system in systems]
        if not found:
            hint = " (the dynamic simulation with localization vo_fused has one)"
            raise ValueError(f"faults.{name}: this run has no {system}" + hint * (system == "imu"))
        consumers = []
        for (x, sensor), port_name in ((f, q) for f in found for q in ports):
            port = sensor.GetOutputPort(port_name)
            consumers += _interpose(
                builder, port,
                lambda p, w=window, r=rate: FaultGate(_model(p), w, "hold", hold_period_s=1.0 / r),
                f"{x}fault_{name}_{port_name}",
            )  # fmt: skip
        record(name, sorted(set(consumers)), window=list(window))

    r = faults.stage_raises
    if r is not None:
        stage = systems.get(r.stage)
        if stage is None or not hasattr(stage, "DeclarePeriodicPublishEvent"):
            raise ValueError(
                f"faults.stage_raises: no stage named {r.stage!r} in this diagram; its stages: "
                + ", ".join(sorted(n for n, s in systems.items() if _is_stage(s)))
            )
        declare_raise(stage, r.at_s)
        record("stage_raises", [r.stage], at_s=r.at_s)
    return done


def declare_raise(system, at_s: float) -> None:
    """Makes `system` raise InjectedFault from an event of its own at simulated time at_s (its
    traceback then runs through the simulator like a stage's own error)."""
    name = system.get_name()

    def fail(context):
        raise InjectedFault(
            f"faults.stage_raises: stage {name} raised at t = {context.get_time():.3f} s (injected)"
        )

    # one event at at_s: a period far beyond any run
    system.DeclarePeriodicPublishEvent(period_sec=1e9, offset_sec=float(at_s), publish=fail)


def _is_stage(system) -> bool:
    """hexdrake's own systems and a user's (LeafSystems declared in Python)."""
    from pydrake.systems.framework import LeafSystem

    return isinstance(system, LeafSystem) and type(system).__module__.split(".")[0] != "pydrake"


def _model(port):
    """A gate's model for an output port: its size (vector port) or a value (abstract port)."""
    from pydrake.systems.framework import PortDataType

    if port.get_data_type() == PortDataType.kVectorValued:
        return port.size()
    return port.Allocate()


def _source_of(builder, input_port):
    for (dst, i), (src, j) in builder.connection_map().items():
        if dst is input_port.get_system() and int(i) == int(input_port.get_index()):
            return src.get_output_port(int(j))
    raise ValueError(f"{input_port.GetFullDescription()} is not connected")


def _interpose(builder, output_port, make_gate, name: str, only=None) -> list[str]:
    """Re-routes every connection from `output_port` (to the systems in `only`, default all)
    through one gate built by make_gate(output_port); returns the consumers' names."""
    src_sys, src_index = output_port.get_system(), int(output_port.get_index())
    dests = [
        dst.get_input_port(int(i))
        for (dst, i), (src, j) in builder.connection_map().items()
        if src is src_sys and int(j) == src_index and (only is None or dst in only)
    ]
    if not dests:
        return []
    gate = builder.AddSystem(make_gate(output_port))
    gate.set_name(name)
    builder.Connect(output_port, gate.get_input_port(0))
    for port in dests:
        builder.Disconnect(output_port, port)
        builder.Connect(gate.get_output_port(0), port)
    return _consumers(builder, gate.get_output_port(0))


def _consumers(builder, output_port) -> list[str]:
    """Names of the systems fed by `output_port`, looking through gates (two faults on one
    signal chain their gates)."""
    names = []
    for (dst, _), (src, j) in builder.connection_map().items():
        if src is output_port.get_system() and int(j) == int(output_port.get_index()):
            if isinstance(dst, FaultGate):
                names += _consumers(builder, dst.get_output_port(0))
            else:
                names.append(dst.get_name())
    return sorted(names)
