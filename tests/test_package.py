import subprocess
import sys

import protocol
from groundstation.cli import build_parser
from onboard_model.map import SemanticMap


def test_cli_help_runs():
    out = subprocess.run(
        [sys.executable, "-m", "groundstation", "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0
    assert "groundstation" in out.stdout


def test_decode_error_carries_field_and_offset():
    err = protocol.TruncatedError("too short", field="tick", offset=2)
    assert isinstance(err, protocol.DecodeError)
    assert err.to_dict() == {
        "error": "TruncatedError",
        "field": "tick",
        "offset": 2,
        "message": "too short",
    }


def test_lab_map_ships_with_the_package():
    m = SemanticMap.lab()
    assert (m.max_x, m.max_y) == (371, 302)
    assert m.resolution == np_float32(0.05)
    assert build_parser().prog == "groundstation"


def np_float32(v):
    import numpy as np

    return float(np.float32(v))
