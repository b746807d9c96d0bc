"""The robot's link to operator stations during a run (issue 13): every message on the diagram's
DrakeLcm is written to an LCM event log (`--log`, timestamps in simulated microseconds) and
sent over ZeroMQ (`--share`); commands that come in are put on the DrakeLcm for the diagram's
command receiver. Between simulation chunks the run's own commands are carried out (save map:
map_<t>.npz in --out; clear map: a new map and pose graph) and every command is acknowledged on
`<robot>/ack`, an operator goal twice: accepted, then reached or unreachable."""

import logging
import os
from pathlib import Path

import lcm as lcm_py

from hexdrake.atomic import user_file_mode
from hexdrake.messages import (
    MessageError,
    ack_t,
    channel,
    command_t,
    split_channel,
)
from hexdrake.messages.codec import COMMAND_KINDS

log = logging.getLogger("hexdrake.sharing")


class RobotLink:
    def __init__(self, lcm, robot: str, *, log_path=None, bridge=None, out_dir=None):
        self.lcm = lcm
        self.robot = robot
        self.bridge = bridge
        self.out_dir = Path(out_dir) if out_dir else Path(".")
        self.now = 0.0
        self.counts: dict[str, int] = {}
        self.bytes: dict[str, int] = {}
        self._log = None
        self.log_path = None if log_path is None else Path(log_path)
        if self.log_path is not None:
            # written as FILE.part and renamed at close (a run killed without warning leaves
            # the .part, readable up to its last whole event)
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._part = self.log_path.with_name(self.log_path.name + ".part")
            self._log = lcm_py.EventLog(str(self._part), "w", overwrite=True)
        self._handled = 0  # serial of the last command handled
        self._rejected = 0
        self._goals: dict[int, command_t] = {}  # serial -> goal command awaiting its outcome
        self.saved: list[Path] = []
        lcm.SubscribeAllChannels(self._on_message)

    # -- messages --------------------------------------------------------------------------------
    def _on_message(self, ch: str, data: bytes) -> None:
        self.counts[ch] = self.counts.get(ch, 0) + 1
        self.bytes[ch] = self.bytes.get(ch, 0) + len(data)
        if self._log is not None:
            self._log.write_event(int(round(self.now * 1e6)), ch, bytes(data))
        if self.bridge is not None and not ch.endswith("/command"):
            self.bridge.send(ch, bytes(data))

    def pump(self, context) -> None:
        """After every simulator step: inbound commands onto the DrakeLcm, then every message
        published since the last pump dispatched (logged, bridged, queued)."""
        self.now = context.get_time()
        if self.bridge is not None:
            for ch, data in self.bridge.poll():
                try:
                    if split_channel(ch, self.robot) != "command":
                        raise MessageError(f"channel {ch!r} does not take messages from stations")
                except MessageError as e:
                    log.warning("refused a message: %s", e)
                    continue
                self.lcm.Publish(ch, data)
        self.lcm.HandleSubscriptions(0)

    def ack(self, c: command_t, accepted: bool, final: bool, detail: str) -> None:
        a = ack_t()
        a.utime = int(round(self.now * 1e6))
        a.command_id, a.station, a.kind = int(c.id), str(c.station), int(c.kind)
        a.accepted, a.final, a.detail = bool(accepted), bool(final), str(detail)[:500]
        self.lcm.Publish(channel(self.robot, "ack"), a.encode())

    # -- between chunks --------------------------------------------------------------------------
    def serve(self, run) -> None:
        """Carries out and acknowledges the commands received since the last call."""
        d = run.exp.diagram
        ctx = run.context
        self.now = ctx.get_time()
        for serial, station, cid, kind, reason in d.GetOutputPort("rejected_commands").Eval(ctx):
            if serial > self._rejected:
                self._rejected = serial
                if cid >= 0:
                    c = command_t()
                    c.id, c.station, c.kind = cid, station, kind
                    self.ack(c, False, True, f"rejected: {reason}")
        for serial, c in d.GetOutputPort("operator_commands").Eval(ctx):
            if serial <= self._handled:
                continue
            self._handled = serial
            self._carry_out(run, serial, c)
        status = d.GetOutputPort("exploration_status").Eval(ctx)
        done = status.get("operator_command", -1)
        result = status.get("operator_result", "")
        if done in self._goals and result not in ("", "following"):
            self.ack(self._goals.pop(done), True, True, result)
        self.lcm.HandleSubscriptions(0)

    def _carry_out(self, run, serial: int, c: command_t) -> None:
        kind = COMMAND_KINDS[c.kind]
        if kind == "save_map":
            try:
                path = self.out_dir / f"map_{self.now:.1f}.npz"
                path.parent.mkdir(parents=True, exist_ok=True)
                run.live_map().save(path)
                self.saved.append(path)
                self.ack(c, True, True, f"saved {path.name}")
            except (OSError, ValueError) as e:
                self.ack(c, False, True, f"save failed: {e}")
        elif kind == "clear_map":
            run.clear_map()
            self.ack(c, True, True, "map cleared")
        elif kind in ("goal", "return_to_start"):
            self._goals[serial] = c
            where = f" ({c.goal[0]:.2f}, {c.goal[1]:.2f})" if kind == "goal" else ""
            self.ack(c, True, False, f"{kind.replace('_', ' ')}{where} accepted")
        elif kind == "resend":
            self.ack(c, True, True, f"resending {c.n_seqs} updates")
        else:  # pause, resume, refresh: done by the diagram at its next update
            self.ack(c, True, True, kind)

    def flush(self, run, max_updates: int = 200) -> int:
        """At the end of a run: map updates until every change of the final map is out (the
        bucket's time is advanced, not the simulation's). Returns the updates sent."""
        sharing = run.exp.sharing
        if sharing is None:
            return 0
        sys = sharing.system
        st = sys.mutable_sharing_state(sys.GetMyMutableContextFromRoot(run.context))
        m = run.live_map()
        if st.map_instance is not None and m.instance != st.map_instance:
            st.sender.new_epoch()
        st.map_instance = m.instance
        p_W = run.exp.diagram.GetOutputPort("pose_estimate").Eval(run.context).translation()
        t = self.now
        n = 0
        for _ in range(max_updates):
            msg = st.sender.update(m, p_W, t)
            if msg is not None:
                st.message = msg
                self.lcm.Publish(channel(self.robot, "map"), msg.encode())
                n += 1
                if st.sender.pending == 0:
                    break
            t += sharing.params.map_period_s
        self.lcm.HandleSubscriptions(0)
        return n

    def close(self) -> None:
        self.lcm.HandleSubscriptions(0)
        if self._log is not None:
            self._log.close()
            self._log = None
            os.chmod(self._part, user_file_mode())
            os.replace(self._part, self.log_path)
        if self.bridge is not None:
            self.bridge.close()
