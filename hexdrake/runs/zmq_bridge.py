"""The sharing messages between processes: ZeroMQ over TCP, one URL per robot (issue 13).

The robot binds a ROUTER socket at its URL (`explore --share tcp://127.0.0.1:PORT`); each
station connects a DEALER socket to it. Every frame pair is [channel, LCM payload] (the same
bytes the robot's DrakeLcm carries). A station is known to the robot from its first message
(it sends a REFRESH command when it connects); from then on every robot message goes to every
known station. Nothing is retried by ZeroMQ beyond TCP: losses (a full queue drops messages)
are repaired by the sequence numbers and resends of hexdrake.sharing.
"""

import logging
from urllib.parse import urlparse

import zmq

log = logging.getLogger("hexdrake.sharing")
MAX_FRAME_BYTES = 4 << 20
QUEUE = 1000  # messages queued per peer before ZeroMQ drops


def check_url(url: str) -> str:
    """A tcp://HOST:PORT URL; ValueError naming what is wrong."""
    u = urlparse(url)
    if u.scheme != "tcp" or not u.hostname or u.port is None:
        raise ValueError(f"expected a URL tcp://HOST:PORT (e.g. tcp://127.0.0.1:5570), got {url!r}")
    return url


class RobotBridge:
    """The robot's end: binds url; send(channel, data) to all stations, poll() -> inbound."""

    def __init__(self, url: str, context: zmq.Context | None = None):
        self._ctx = context or zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.ROUTER)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.SNDHWM, QUEUE)
        self._sock.setsockopt(zmq.MAXMSGSIZE, MAX_FRAME_BYTES)
        try:
            self._sock.bind(check_url(url))
        except zmq.ZMQError as e:  # the port is taken, the host is not this machine's, ...
            self._sock.close(0)
            raise OSError(f"cannot bind {url}: {e}") from e
        self.url = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.peers: set[bytes] = set()
        self.sent_bytes = 0

    def send(self, channel: str, data: bytes) -> None:
        for peer in list(self.peers):
            try:
                self._sock.send_multipart([peer, channel.encode(), data], flags=zmq.NOBLOCK)
                self.sent_bytes += len(data)
            except zmq.Again:  # that station's queue is full: dropped (resends repair it)
                pass
            except zmq.ZMQError as e:
                log.warning("dropped a station: %s", e)
                self.peers.discard(peer)

    def poll(self, limit: int = 1000) -> list[tuple[str, bytes]]:
        out = []
        for _ in range(limit):
            try:
                frames = self._sock.recv_multipart(flags=zmq.NOBLOCK)
            except zmq.Again:
                break
            if len(frames) != 3:
                log.warning("refused a frame of %d parts (expected [channel, payload])",
                            len(frames) - 1)  # fmt: skip
                continue
            peer, ch, data = frames
            self.peers.add(peer)
            try:
                out.append((ch.decode("ascii"), data))
            except UnicodeDecodeError:
                log.warning("refused a message with a non-ASCII channel name")
        return out

    def close(self) -> None:
        self._sock.close(0)


class StationBridge:
    """A station's end: connects to the robot's url."""

    def __init__(self, url: str, context: zmq.Context | None = None):
        self._ctx = context or zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.DEALER)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.MAXMSGSIZE, MAX_FRAME_BYTES)
        self._sock.connect(check_url(url))
        self.received_bytes = 0

    def send(self, channel: str, data: bytes) -> None:
        try:
            self._sock.send_multipart([channel.encode(), data], flags=zmq.NOBLOCK)
        except zmq.Again:
            log.warning("robot not reachable: a %s message was dropped", channel)

    def poll(self, timeout_ms: int = 0, limit: int = 10000) -> list[tuple[str, bytes]]:
        out = []
        if timeout_ms and not self._sock.poll(timeout_ms):
            return out
        for _ in range(limit):
            try:
                frames = self._sock.recv_multipart(flags=zmq.NOBLOCK)
            except zmq.Again:
                break
            if len(frames) != 2:
                log.warning("refused a frame of %d parts", len(frames))
                continue
            try:
                out.append((frames[0].decode("ascii"), frames[1]))
                self.received_bytes += len(frames[1])
            except UnicodeDecodeError:
                log.warning("refused a message with a non-ASCII channel name")
        return out

    def close(self) -> None:
        self._sock.close(0)
