"""Map sharing over a network (issue 13): quantised tiles, tile diffing, the token bucket,
sequence numbers and resends (sender), and the map a station builds from what it receives
(receiver). Pure numpy; the Drake systems and the ZeroMQ bridge wrap it (hexdrake.systems,
hexdrake.runs.sharing)."""

from hexdrake.sharing.bucket import TokenBucket
from hexdrake.sharing.params import SharingParams
from hexdrake.sharing.receiver import MapReceiver, update_points
from hexdrake.sharing.sender import MapSender

__all__ = ["MapReceiver", "MapSender", "SharingParams", "TokenBucket", "update_points"]
