"""The Meshcat server of a run (DESIGN.md: loopback unless the user names an address).

Drake's Meshcat always starts a web server, also when it only records the replay. Asked for a
live view it binds `localhost` (Drake's default ports 7000-7099) unless the user names a host
(`--meshcat-host`: anyone who can reach that address can watch and press the buttons); kept
only for the replay it binds 127.0.0.1 on a free port and says nothing about it.
"""

import logging

from pydrake.geometry import Meshcat, MeshcatParams

LOCALHOST = "localhost"
RECORDING_HOST = "127.0.0.1"


def open_meshcat(*, show: bool, host: str | None = None, port: int | None = None) -> Meshcat:
    """A Meshcat for a live view (show=True: host default localhost, port default Drake's) or
    for recording only (show=False: 127.0.0.1, a free port, Drake's "listening" line kept
    quiet)."""
    params = MeshcatParams()
    if show:
        params.host = host or LOCALHOST
        params.port = port
        return Meshcat(params)
    params.host = host or RECORDING_HOST
    params.port = 0 if port is None else port  # 0: the system picks a free port
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        return Meshcat(params)
    finally:
        drake_log.setLevel(level)
