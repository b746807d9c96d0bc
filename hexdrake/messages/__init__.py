"""The LCM messages a robot and an operator station exchange (map updates, pose, path, status,
operator commands and their acknowledgements): the `.lcm` types in lcmtypes/, the Python that
`lcm-gen -p` made of them in hexdrake_lcm/ (committed, checked against the .lcm files by
tests/test_messages.py), and checked decoding (hexdrake.messages.codec).
"""

from hexdrake.messages.codec import (
    CHANNELS,
    MessageError,
    channel,
    decode,
    split_channel,
    valid_robot_name,
)
from hexdrake.messages.hexdrake_lcm import (
    ack_t,
    command_t,
    map_update_t,
    path_t,
    pose_t,
    status_t,
)

__all__ = [
    "CHANNELS",
    "MessageError",
    "ack_t",
    "channel",
    "command_t",
    "decode",
    "map_update_t",
    "path_t",
    "pose_t",
    "split_channel",
    "status_t",
    "valid_robot_name",
]
