"""Zenoh face of the bridge (DESIGN 5): session config, the publisher sink, flight commands.

See docs/zenoh.md for every key and payload.
"""

from groundstation.zenoh_bridge.commands import ZenohBridge, ZenohCommandServer, parse_command
from groundstation.zenoh_bridge.config import (
    DEFAULT_ENDPOINT,
    DEFAULT_NAME,
    add_zenoh_arguments,
    config_dict,
    config_from_args,
    key_prefix,
    loopback_config,
    open_session,
)
from groundstation.zenoh_bridge.publisher import KEYS, ZenohPublisher

__all__ = [
    "DEFAULT_ENDPOINT",
    "DEFAULT_NAME",
    "KEYS",
    "ZenohBridge",
    "ZenohCommandServer",
    "ZenohPublisher",
    "add_zenoh_arguments",
    "config_dict",
    "config_from_args",
    "key_prefix",
    "loopback_config",
    "open_session",
    "parse_command",
]
