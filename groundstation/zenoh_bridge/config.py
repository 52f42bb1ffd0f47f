"""Zenoh session configuration: loopback-only unless the operator opts in (DESIGN 5).

Zenoh's own defaults scout the LAN by UDP multicast and gossip and listen on every
interface, so every session the project opens gets an explicit config from here: peer mode,
multicast and gossip scouting off, ``tcp/127.0.0.1:7447`` as the only endpoint. Real
networks are opt-in with the command-line flags (same shape as zenoh-python's examples,
prefixed so they do not collide with ours):

``--zenoh-listen ENDPOINT`` (repeatable)  listen here instead of the default
``--zenoh-connect ENDPOINT`` (repeatable) connect to a peer or a ``zenohd`` router
``--zenoh-config FILE``                   start from a JSON5 config file (flags still apply)
``--zenoh-mode peer|client``
``--name NAME``                           key prefix ``cf/NAME/...`` (default ``cf``)

The bridge listens (``role="listen"``); tools that attach to it (``subscribe``, tests)
connect to its endpoint and listen nowhere (``role="connect"``).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence

import zenoh

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
DEFAULT_NAME = "cf"
_BAD_NAME_CHARS = set("/*$?#")


def config_dict(listen: Sequence[str] = (DEFAULT_ENDPOINT,), connect: Sequence[str] = (),
                mode: str = "peer") -> dict[str, object]:  # fmt: skip
    """The project's config as a plain dict (what :func:`loopback_config` loads)."""
    if mode not in ("peer", "client"):
        raise ValueError(f"zenoh mode must be 'peer' or 'client', got {mode!r}")
    return {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }


def loopback_config(listen: Sequence[str] = (DEFAULT_ENDPOINT,), connect: Sequence[str] = (),
                    mode: str = "peer") -> zenoh.Config:  # fmt: skip
    """A session config with scouting off and exactly these endpoints."""
    return zenoh.Config.from_json5(json.dumps(config_dict(listen, connect, mode)))


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, name: bool = True) -> None:
    g = parser.add_argument_group("zenoh (default: loopback only, tcp/127.0.0.1:7447)")
    g.add_argument("--zenoh-listen", metavar="ENDPOINT", action="append", default=None,
                   help="endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447")  # fmt: skip
    g.add_argument("--zenoh-connect", metavar="ENDPOINT", action="append", default=None,
                   help="endpoint to connect to (repeatable), e.g. a zenohd router "
                        "tcp/192.168.1.10:7447")  # fmt: skip
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="zenoh JSON5 config file to start from (the flags above still apply)")  # fmt: skip
    g.add_argument("--zenoh-mode", choices=("peer", "client"), default=None,
                   help="session mode (default peer)")  # fmt: skip
    if name:
        g.add_argument("--name", default=DEFAULT_NAME, type=check_name,
                       help="key prefix: keys are cf/NAME/... (default cf)")  # fmt: skip


def check_name(name: str) -> str:
    """A drone name usable as one key-expression chunk."""
    if not name or _BAD_NAME_CHARS & set(name) or name != name.strip():
        raise argparse.ArgumentTypeError(f"invalid name {name!r}: one chunk, no / * $ ? #")
    return name


def config_from_args(args: argparse.Namespace, role: str = "listen") -> zenoh.Config:
    """The session config the flags ask for. ``role`` picks the default endpoints:
    ``"listen"`` (the bridge: listen on 127.0.0.1:7447) or ``"connect"`` (a client tool:
    connect to it, listen nowhere)."""
    if role not in ("listen", "connect"):
        raise ValueError(f"role must be 'listen' or 'connect', got {role!r}")
    listen = getattr(args, "zenoh_listen", None)
    connect = getattr(args, "zenoh_connect", None)
    mode = getattr(args, "zenoh_mode", None)
    path = getattr(args, "zenoh_config", None)
    if path:
        conf = zenoh.Config.from_file(path)
        if listen is not None:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if connect is not None:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        if mode is not None:
            conf.insert_json5("mode", json.dumps(mode))
        return conf
    if listen is None and connect is None:
        listen, connect = ([DEFAULT_ENDPOINT], []) if role == "listen" else ([], [DEFAULT_ENDPOINT])
    return loopback_config(listen or (), connect or (), mode or "peer")


def open_session(config: zenoh.Config) -> zenoh.Session:
    return zenoh.open(config)


def key_prefix(name: str = DEFAULT_NAME) -> str:
    return f"cf/{check_name(name)}"
