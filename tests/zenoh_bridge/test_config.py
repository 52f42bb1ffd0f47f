"""The session config the command-line flags produce."""

from __future__ import annotations

import argparse
import json

import pytest

from groundstation.zenoh_bridge.config import add_zenoh_arguments, config_from_args


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    return p.parse_args(list(argv))


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_defaults_by_role():
    bridge = config_from_args(_args(), role="listen")
    assert _get(bridge, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(bridge, "connect/endpoints") == []
    tool = config_from_args(_args(), role="connect")
    assert _get(tool, "listen/endpoints") == []
    assert _get(tool, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    for conf in (bridge, tool):
        assert _get(conf, "scouting/multicast/enabled") is False
        assert _get(conf, "scouting/gossip/enabled") is False
        assert _get(conf, "mode") == "peer"


def test_flags_replace_the_defaults():
    conf = config_from_args(_args("--zenoh-connect", "tcp/10.0.0.5:7447", "--zenoh-connect",
                                  "tcp/10.0.0.6:7447", "--zenoh-mode", "client"))  # fmt: skip
    assert _get(conf, "connect/endpoints") == ["tcp/10.0.0.5:7447", "tcp/10.0.0.6:7447"]
    assert _get(conf, "listen/endpoints") == []
    assert _get(conf, "mode") == "client"
    assert _get(conf, "scouting/multicast/enabled") is False


def test_config_file_then_flags(tmp_path):
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", scouting: { multicast: { enabled: false } },\n'
                    '  listen: { endpoints: ["tcp/127.0.0.1:7999"] } }')  # fmt: skip
    conf = config_from_args(_args("--zenoh-config", str(path)))
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7999"]
    conf = config_from_args(_args("--zenoh-config", str(path), "--zenoh-listen",
                                  "tcp/127.0.0.1:7000"))  # fmt: skip
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7000"]


def test_name_must_be_one_key_chunk():
    assert _args("--name", "drone_2").name == "drone_2"
    for bad in ("a/b", "*", "x$", ""):
        with pytest.raises(SystemExit):
            _args("--name", bad)
