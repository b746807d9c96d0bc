"""Stopping a run cleanly: SIGINT (Ctrl-C) and SIGTERM ask the run to stop; the simulator's
monitor sees the request at the next step and ends AdvanceTo with a "reached termination" status
(no exception is ever raised inside a system's callback), and the run writes its outputs for the
time reached. A second signal is not caught: a second Ctrl-C aborts at once.
"""

import contextlib
import signal
import threading
from collections.abc import Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """A stop asked for from outside the simulation (a signal, a button, a caller)."""

    def __init__(self) -> None:
        self.reason: str | None = None  # e.g. "SIGINT"; None while no stop was asked
        self.signal: int | None = None

    def __bool__(self) -> bool:
        return self.reason is not None

    def request(self, reason: str, signum: int | None = None) -> None:
        if self.reason is None:
            self.reason, self.signal = reason, signum


@contextlib.contextmanager
def stop_on_signals(stop: StopRequest) -> Iterator[StopRequest]:
    """While inside, SIGINT and SIGTERM set `stop` (once; the signal's previous handler is put
    back at the first one, so a second Ctrl-C raises KeyboardInterrupt and a second SIGTERM
    terminates). Outside the main thread signals cannot be caught: nothing is installed."""
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}

    def handler(signum, frame):
        stop.request(signal.Signals(signum).name, signum)
        for s, h in previous.items():  # the next signal is not ours to soften
            signal.signal(s, h)

    for s in STOP_SIGNALS:
        signal.signal(s, handler)
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
