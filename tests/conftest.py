import shutil
import signal
import warnings

import pytest


def pytest_collection_modifyitems(config, items):
    if shutil.which("dot") is None:
        skip = pytest.mark.skip(reason="Graphviz 'dot' is not installed")
        for item in items:
            if "needs_graphviz" in item.keywords:
                item.add_marker(skip)


from sensor_rig import run  # noqa: E402, F401 - the session-wide sensor rig fixture


@pytest.fixture(autouse=True)
def _signal_handlers_restored():
    """Each test leaves SIGINT and SIGTERM as it found them. A library that replaces them (or sets
    them to SIG_IGN, which child processes inherit: a subprocess'd `explore` then ignores Ctrl-C)
    would break the signal tests that follow; the handlers are put back and the test named."""
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in before.items():
        if signal.getsignal(s) is not h:
            name = signal.Signals(s).name
            warnings.warn(f"{name}'s handler was changed by this test; restored", stacklevel=2)
            signal.signal(s, h)
