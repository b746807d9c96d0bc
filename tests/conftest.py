import shutil

import pytest


def pytest_collection_modifyitems(config, items):
    if shutil.which("dot") is None:
        skip = pytest.mark.skip(reason="Graphviz 'dot' is not installed")
        for item in items:
            if "needs_graphviz" in item.keywords:
                item.add_marker(skip)


from sensor_rig import run  # noqa: E402, F401 - the session-wide sensor rig fixture
