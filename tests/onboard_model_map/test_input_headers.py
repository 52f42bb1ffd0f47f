"""odom.h / scan.h / sem_q.h: golden round trips, validation, and gcc as the final judge."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from groundstation.cli import main as cli_main
from onboard_model.cheaders import (
    CHeaderError,
    c_float_literal,
    export_inputs_headers,
    import_inputs_headers,
    validate_inputs,
)

from .ccompile import compile_and_run, needs_gcc

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"
KEYS = ("odom", "scan", "detections")


def load_inputs(case: str) -> dict[str, np.ndarray]:
    with np.load(GOLDEN / f"{case}.inputs.npz") as d:
        return {k: d[k] for k in d.files}


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return (
        a.dtype == b.dtype == np.float32
        and a.shape == b.shape
        and np.array_equal(a.view(np.uint32), b.view(np.uint32))
    )


@pytest.mark.parametrize("case", ["seq_a", "seq_b"])
def test_golden_inputs_round_trip_bit_identical(case: str, tmp_path: Path) -> None:
    inputs = load_inputs(case)
    paths = export_inputs_headers(inputs, tmp_path)
    assert {p.name for p in paths.values()} == {"odom.h", "scan.h", "sem_q.h"}
    back = import_inputs_headers(tmp_path)
    for key in KEYS:
        assert same_bits(back[key], inputs[key]), key
    meta = json.loads(str(back["meta"]))
    assert meta["rows"] == inputs["odom"].shape[0]
    assert meta["detection_rows"] == inputs["detections"].shape[0]
    assert (meta["seed"], meta["particle_num"]) == (13, 4096)


def test_declarations_are_the_firmwares(tmp_path: Path) -> None:
    export_inputs_headers(load_inputs("seq_b"), tmp_path)
    assert "float input_odom[][7] = {" in (tmp_path / "odom.h").read_text()
    assert "float input_scan[][89] = {" in (tmp_path / "scan.h").read_text()
    assert "float detection_input[][62] = {" in (tmp_path / "sem_q.h").read_text()


def awkward_inputs(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Inputs full of hard float cases: -0.0, subnormals, extremes, random bit patterns."""
    raw = rng.integers(0, 2**32, size=(40, 89), dtype=np.uint64).astype(np.uint32)
    raw[(raw >> 23) & 0xFF == 0xFF] &= 0xBFFFFFFF  # clear an exponent bit: no inf/NaN
    scan = raw.view(np.float32).copy()
    specials = np.array(
        [0.0, -0.0, 1e-45, -1e-45, 1.1754942e-38, 1.1754944e-38, 3.4028235e38, -3.4028235e38],
        dtype=np.float32,
    )
    scan[0, : specials.size] = specials
    odom = rng.standard_normal((40, 7)).astype(np.float32)
    odom[:, 0] = np.arange(40, dtype=np.float32) * np.float32(66.7)
    odom[1, 1] = -0.0
    det = np.zeros((3, 62), dtype=np.float32)
    det[0, :8] = [10.0, 1, 7, 0.88, 0, 180.48, 172.88, 0.8684]
    det[1, :2] = [20.0, 0]
    det[2, :14] = [30.5, 2, 12, 1e-45, -0.0, 236.0, 188.5, 0.3, 0, 1, 2, 3, 4, 0.95]
    return {"odom": odom, "scan": scan, "detections": det}


def test_awkward_floats_round_trip(tmp_path: Path) -> None:
    inputs = awkward_inputs(np.random.default_rng(7))
    export_inputs_headers(inputs, tmp_path)
    back = import_inputs_headers(tmp_path)
    for key in KEYS:
        assert same_bits(back[key], inputs[key]), key


C_DUMP = r"""
#include <inttypes.h>
#include <stdio.h>
#include <string.h>
#include "odom.h"
#include "scan.h"
#include "sem_q.h"

static void dump(const char *name, const float *a, size_t n) {
    for (size_t i = 0; i < n; ++i) {
        uint32_t b;
        memcpy(&b, &a[i], sizeof b);
        printf("%s %08" PRIx32 "\n", name, b);
    }
}

int main(void) {
    /* the firmware counts its rows exactly like this */
    int num_steps = sizeof(input_odom) / (7 * sizeof(float));
    printf("rows %d %zu %zu\n", num_steps, sizeof(input_scan) / (89 * sizeof(float)),
           sizeof(detection_input) / (62 * sizeof(float)));
    dump("odom", &input_odom[0][0], sizeof(input_odom) / sizeof(float));
    dump("scan", &input_scan[0][0], sizeof(input_scan) / sizeof(float));
    dump("detections", &detection_input[0][0], sizeof(detection_input) / sizeof(float));
    return 0;
}
"""


def parse_dump(out: str) -> tuple[list[int], dict[str, np.ndarray]]:
    lines = out.splitlines()
    rows = [int(x) for x in lines[0].split()[1:]]
    words: dict[str, list[int]] = {k: [] for k in KEYS}
    for line in lines[1:]:
        name, hexbits = line.split()
        words[name].append(int(hexbits, 16))
    return rows, {k: np.array(v, dtype=np.uint32) for k, v in words.items()}


@needs_gcc
@pytest.mark.parametrize("which", ["seq_a", "awkward"])
def test_gcc_reads_the_exported_headers_as_the_same_bits(which: str, tmp_path: Path) -> None:
    inputs = load_inputs("seq_a") if which == "seq_a" else awkward_inputs(np.random.default_rng(3))
    hdr = tmp_path / "hdr"
    export_inputs_headers(inputs, hdr)
    rows, dumped = parse_dump(compile_and_run(C_DUMP, tmp_path, [hdr]))
    assert rows == [inputs["odom"].shape[0], inputs["scan"].shape[0], inputs["detections"].shape[0]]
    for key in KEYS:
        assert np.array_equal(dumped[key], inputs[key].reshape(-1).view(np.uint32)), key


@needs_gcc
def test_importer_converts_literals_like_gcc(tmp_path: Path) -> None:
    # Headers in the README's style (unsuffixed double literals, integers, odd spacing) and
    # literals that need care: double rounding, ties, subnormals, hex floats, huge integers.
    mid = Fraction(1) + Fraction(1, 2**24)
    above_mid = str(float(mid))  # exactly the midpoint as a double: ties to even
    tricky = [
        "87039.425", "0.062074657529592514", "-7.475267565375308e-05", "8", "0", "256",
        "0.8425", "1.0000000596046448", "1.00000005960464477539062500000000000001",
        "1.00000005960464477539062500000000000001f", above_mid, above_mid + "f",
        "1e-45", "7e-46", "7.1e-46f", "-0x1.8p-3", "0x1p-149f", "16777217", "4294967295",
        "3.4028234663852886e38", "1.5e-39", "-0.0", "+.25e+1", "00017", "0x11",
    ]  # fmt: skip
    width = 7
    padded = tricky + ["0"] * (-len(tricky) % width)
    rows = [padded[i : i + width] for i in range(0, len(padded), width)]
    body = ", \n".join("{ " + ", ".join(r) + " }" for r in rows)
    (tmp_path / "odom.h").write_text(f"float input_odom[][7] = {{{body}}};")
    scan = ", ".join(["0.0"] * 89)
    (tmp_path / "scan.h").write_text(
        "float input_scan[][89] = {" + ", ".join(f"{{ {scan} }}" for _ in rows) + "};"
    )
    (tmp_path / "sem_q.h").write_text(
        "float detection_input[][62] = {{ 24440.0, 1, 8, 90, 0, 256, 56, 0.8425, 0.0 }};"
    )
    ours = import_inputs_headers(tmp_path)
    rows_c, dumped = parse_dump(compile_and_run(C_DUMP, tmp_path, [tmp_path]))
    assert rows_c == [len(rows), len(rows), 1]
    for key in KEYS:
        assert np.array_equal(dumped[key], ours[key].reshape(-1).view(np.uint32)), key
    flat = ours["odom"].reshape(-1)
    assert flat[8] == np.float32(1.0)  # double constant lands on the midpoint, ties to even
    assert flat[9] == np.nextafter(np.float32(1.0), np.float32(2))  # f suffix: rounded once


def test_validation_errors(tmp_path: Path) -> None:
    good = awkward_inputs(np.random.default_rng(1))
    validate_inputs(good)

    def broken(key: str, fn) -> dict[str, np.ndarray]:
        d = {k: v.copy() for k, v in good.items()}
        d[key] = fn(d[key])
        return d

    def set_at(r: int, c: int, v: float):
        def f(a: np.ndarray) -> np.ndarray:
            a[r, c] = v
            return a

        return f

    cases = [
        (broken("odom", set_at(3, 2, np.nan)), r"odom\[3\]\[2\] is .*nan"),
        (broken("scan", set_at(5, 70, np.inf)), r"scan\[5\]\[70\].*inf/NaN"),
        (broken("detections", set_at(0, 1, 11)), "count n.*not an integer 0..10"),
        (broken("detections", set_at(0, 1, 1.5)), "count n"),
        (broken("detections", set_at(0, 2, 13)), "class 13.0 is not an integer 0..12"),
        (broken("detections", set_at(0, 2, 2.5)), "class 2.5"),
        (broken("scan", lambda a: a[:-1]), "odom has 40 rows but scan has 39"),
        (broken("odom", lambda a: a[:, :6]), r"odom must have shape \(rows, 7\)"),
        (broken("odom", lambda a: a.astype(np.float64)), "must be float32"),
        (broken("detections", lambda a: a[:0]), "has no rows"),
        ({k: v for k, v in good.items() if k != "scan"}, "no 'scan' array"),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            export_inputs_headers(bad, tmp_path / "x")
    # an unused slot's class is not checked (the firmware never reads it)
    validate_inputs(broken("detections", set_at(1, 2, 99)))


def test_ub_box_only_warns(caplog: pytest.LogCaptureFixture) -> None:
    d = awkward_inputs(np.random.default_rng(2))
    d["detections"][0, 5:7] = [240.0, 190.0]  # slot 0: x2 >= 236 and y2 >= 189
    validate_inputs(d)
    assert "read past its array" in caplog.text


def test_import_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="odom.h"):
        import_inputs_headers(tmp_path)
    export_inputs_headers(load_inputs("seq_b"), tmp_path)
    (tmp_path / "scan.h").write_text("float input_scan[][88] = {{0}};")
    with pytest.raises(CHeaderError, match=r"expected \(rows, 89\)"):
        import_inputs_headers(tmp_path)
    (tmp_path / "scan.h").write_text("double input_scan[][89] = {{0}};")
    with pytest.raises(CHeaderError, match="expected float32"):
        import_inputs_headers(tmp_path)
    (tmp_path / "scan.h").write_text("float other[][89] = {{0}};")
    with pytest.raises(CHeaderError, match="no array named 'input_scan'.*other"):
        import_inputs_headers(tmp_path)


def test_cli_import_firmware(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    inputs = load_inputs("seq_a")
    export_inputs_headers(inputs, tmp_path / "hdr")
    out = tmp_path / "inputs.npz"
    rc = cli_main(["import-firmware", str(tmp_path / "hdr"), "-o", str(out), "--seed", "5"])
    assert rc == 0
    assert "600 odometry/scan rows, 82 detection rows" in capsys.readouterr().out
    with np.load(out) as d:
        for key in KEYS:
            assert same_bits(d[key], inputs[key]), key
        assert json.loads(str(d["meta"]))["seed"] == 5
    rc = cli_main(["import-firmware", str(tmp_path / "missing"), "-o", str(out)])
    assert rc == 2 and "not a directory" in capsys.readouterr().err
    (tmp_path / "hdr" / "sem_q.h").write_text("float detection_input[][62] = {{1 2}};")
    assert cli_main(["import-firmware", str(tmp_path / "hdr"), "-o", str(out)]) == 1
    assert "expected ',' or '}'" in capsys.readouterr().err


def test_cli_import_firmware_with_map(tmp_path: Path) -> None:
    from onboard_model.map import SemanticMap

    lab = SemanticMap.lab()
    export_inputs_headers(load_inputs("seq_b"), tmp_path)
    lab.to_headers(tmp_path)
    rc = cli_main(
        [
            "import-firmware",
            str(tmp_path),
            "-o",
            str(tmp_path / "i.npz"),
            "--map-out",
            str(tmp_path / "m.npz"),
        ]
    )
    assert rc == 0
    back = SemanticMap.from_npz(tmp_path / "m.npz")
    assert back.sha256 == lab.sha256


def test_literal_writer_is_what_the_headers_use(tmp_path: Path) -> None:
    inputs = awkward_inputs(np.random.default_rng(5))
    export_inputs_headers(inputs, tmp_path)
    text = (tmp_path / "odom.h").read_text()
    assert c_float_literal(inputs["odom"][1, 1]) == "-0.0f" and "-0.0f" in text


def test_cli_import_firmware_map_with_mcl_config(tmp_path: Path) -> None:
    from onboard_model.map import SemanticMap
    from onboard_model.mapbuild import build_semantic_map

    from .test_map_headers import MCL_CONFIG_LIKE

    tiny = build_semantic_map(GOLDEN.parent / "floorplan" / "tiny.yaml")
    export_inputs_headers(load_inputs("seq_b"), tmp_path / "in")
    tiny.to_headers(tmp_path / "map")
    (tmp_path / "MCL_config.h").write_text(MCL_CONFIG_LIKE)
    args = ["import-firmware", str(tmp_path / "in"), "-o", str(tmp_path / "i.npz")]
    args += ["--map-out", str(tmp_path / "m.npz"), "--map-dir", str(tmp_path / "map")]
    assert cli_main([*args, "--mcl-config", str(tmp_path / "MCL_config.h")]) == 0
    assert SemanticMap.from_npz(tmp_path / "m.npz").sha256 == tiny.sha256
    # a MAX_Y in the config that does not match the arrays is an error
    (tmp_path / "MCL_config.h").write_text(MCL_CONFIG_LIKE.replace("MAX_Y ( 16 )", "MAX_Y 302"))
    assert cli_main([*args, "--mcl-config", str(tmp_path / "MCL_config.h")]) == 1


def test_firmware_headers_replay_bit_exact_in_verify(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    # The whole chain a user runs: golden inputs and the lab map as firmware headers, back
    # through import-firmware, then the bit-exact model against the C trace.
    from onboard_model import verify
    from onboard_model.map import SemanticMap

    export_inputs_headers(load_inputs("seq_b"), tmp_path)
    SemanticMap.lab().to_headers(tmp_path)
    inputs, map_npz = tmp_path / "inputs.npz", tmp_path / "map.npz"
    args = ["import-firmware", str(tmp_path), "-o", str(inputs), "--map-out", str(map_npz)]
    assert cli_main([*args, "--seed", "5", "--particle-num", "1024"]) == 0
    trace = GOLDEN / "seq_b.trace.npz"
    rc = verify.main([str(inputs), str(trace), "--map", str(map_npz), "--no-progress"])
    out = capsys.readouterr().out
    assert "events bit-exact: 212/212" in out
    assert rc == 0
