"""map.h / edt.h: export in the firmware's layout, import back, and what gcc makes of them."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from onboard_model.cheaders import (
    CHeaderError,
    edt_header_text,
    export_map_headers,
    import_map_headers,
    map_header_text,
    read_numeric_defines,
)
from onboard_model.map import SemanticMap

from .ccompile import compile_and_run, needs_gcc

GOLDEN_MAP = Path(__file__).resolve().parents[1] / "data" / "golden" / "map_lab.npz"

# SHA-256 of the published ETH-PBL/Nano-SMCL data/map.h and data/edt.h (commit f7d820fd),
# whose prefixes FORMAT.md also lists.
FIRMWARE_MAP_H_SHA256 = "15971a550364d8670d7a171ff931d6d507e868b95ccc591a629a6d0079acbaac"
FIRMWARE_EDT_H_SHA256 = "7dc597dd4af942c628f7fb332e35d755182c1771020727bcda96b026b6d8d8a9"


@pytest.fixture(scope="module")
def lab() -> SemanticMap:
    return SemanticMap.from_npz(GOLDEN_MAP)


def test_plain_export_is_byte_identical_to_the_published_headers(lab: SemanticMap) -> None:
    map_text = map_header_text(lab, provenance=False)
    edt_text = edt_header_text(lab, provenance=False)
    assert map_text.startswith("PI_L2 uint16_t toy_map [302][371] = {{0, 0, ")
    assert edt_text.startswith("PI_L2 uint8_t toy_edt [302][371] = {{229, 225, ")
    assert hashlib.sha256(map_text.encode()).hexdigest() == FIRMWARE_MAP_H_SHA256
    assert hashlib.sha256(edt_text.encode()).hexdigest() == FIRMWARE_EDT_H_SHA256


@pytest.mark.parametrize("provenance", [True, False])
def test_import_gives_exactly_the_lab_arrays(
    lab: SemanticMap, tmp_path: Path, provenance: bool
) -> None:
    map_h, edt_h = export_map_headers(lab, tmp_path, provenance=provenance)
    back = import_map_headers(map_h, edt_h, template=lab, name="lab")
    assert back.grid.dtype == np.uint16 and back.edt.dtype == np.uint8
    assert np.array_equal(back.grid, lab.grid) and np.array_equal(back.edt, lab.edt)
    assert back.sha256 == lab.sha256


def test_npz_headers_npz_round_trip_is_bit_identical(lab: SemanticMap, tmp_path: Path) -> None:
    map_h, edt_h = lab.to_headers(tmp_path)
    SemanticMap.from_headers(map_h, edt_h).to_npz(tmp_path / "back.npz")
    with np.load(GOLDEN_MAP) as a, np.load(tmp_path / "back.npz") as b:
        for key in ("map", "edt", "resolution", "origin_x", "origin_y", "max_x", "max_y"):
            assert a[key].dtype == b[key].dtype, key
            assert a[key].tobytes() == b[key].tobytes(), key
        for key in ("angles", "conf_th", "loc_classes", "class_names"):
            assert np.array_equal(a[key], b[key]), key


def test_provenance_comment_names_the_geometry(lab: SemanticMap) -> None:
    text = map_header_text(lab)
    assert "#define MAX_X 371" in text and "#define MAX_Y 302" in text
    assert "#define MCL_origin_x -9.94f" in text and "#define MCL_origin_y -7.688f" in text
    assert "#define RESOLUTION 0.05f" in text
    assert lab.sha256 in text


def test_geometry_overrides(lab: SemanticMap, tmp_path: Path) -> None:
    map_h, edt_h = export_map_headers(lab, tmp_path)
    m = import_map_headers(map_h, edt_h, resolution=0.1, origin_x=1.0, origin_y=-2.0)
    assert (m.resolution, m.origin_x, m.origin_y) == (float(np.float32(0.1)), 1.0, -2.0)


def test_shape_mismatch_and_wrong_types(lab: SemanticMap, tmp_path: Path) -> None:
    map_h, _ = export_map_headers(lab, tmp_path)
    small = tmp_path / "small_edt.h"
    small.write_text("PI_L2 uint8_t toy_edt [2][3] = {{1, 2, 3}, {4, 5, 6}};")
    with pytest.raises(CHeaderError, match="differ in shape"):
        import_map_headers(map_h, small)
    swapped = tmp_path / "swapped.h"
    swapped.write_text("PI_L2 uint8_t toy_map [1][2] = {{1, 2}};")
    with pytest.raises(CHeaderError, match="expected uint16"):
        import_map_headers(swapped, small)
    with pytest.raises(CHeaderError, match="no array named 'toy_map'"):
        import_map_headers(small, small)
    with pytest.raises(FileNotFoundError):
        import_map_headers(tmp_path / "nope.h", small)


@needs_gcc
@pytest.mark.parametrize("provenance", [True, False])
def test_gcc_compiles_the_exported_map_to_the_same_memory(
    lab: SemanticMap, tmp_path: Path, provenance: bool
) -> None:
    hdr = tmp_path / "hdr"
    export_map_headers(lab, hdr, provenance=provenance)
    program = r"""
#include <stdint.h>
#include <stdio.h>
#include "map.h"
#include "edt.h"
int main(void) {
    FILE *f = fopen("map.bin", "wb");
    if (!f || fwrite(toy_map, sizeof toy_map, 1, f) != 1) return 1;
    fclose(f);
    f = fopen("edt.bin", "wb");
    if (!f || fwrite(toy_edt, sizeof toy_edt, 1, f) != 1) return 1;
    fclose(f);
    printf("%zu %zu %zu\n", sizeof toy_map / sizeof toy_map[0], sizeof toy_map[0] / sizeof toy_map[0][0], sizeof toy_edt);
    return 0;
}
"""
    # The published header relies on pmsis.h for PI_L2; the provenance header carries a fallback.
    flags = [] if provenance else ["-DPI_L2="]
    out = compile_and_run(program, tmp_path, [hdr], flags)
    assert out.split() == ["302", "371", str(302 * 371)]
    grid = np.fromfile(tmp_path / "map.bin", dtype="<u2").reshape(302, 371)
    edt = np.fromfile(tmp_path / "edt.bin", dtype="u1").reshape(302, 371)
    assert np.array_equal(grid, lab.grid) and np.array_equal(edt, lab.edt)


MCL_CONFIG_LIKE = """
#ifndef CONFIG_H
#define CONFIG_H
#define PARTICLE_NUM 1024 // a comment
#define RESOLUTION 0.1f
#define MAX_X 24
#define MAX_Y ( 16 )
#define MCL_origin_x -0.95f   /* trailing block comment */
#define MCL_origin_y -0.55
#define NOT_A_NUMBER (MAX_X * 2)
#define FLAG
#endif
"""


def test_read_numeric_defines(tmp_path: Path) -> None:
    p = tmp_path / "MCL_config.h"
    p.write_text(MCL_CONFIG_LIKE)
    d = read_numeric_defines(p)
    assert d == {
        "PARTICLE_NUM": 1024,
        "RESOLUTION": float(np.float32(0.1)),
        "MAX_X": 24,
        "MAX_Y": 16,
        "MCL_origin_x": float(np.float32(-0.95)),
        "MCL_origin_y": -0.55,
    }


def test_import_with_mcl_config_geometry(tmp_path: Path) -> None:
    from onboard_model.mapbuild import build_semantic_map

    plan = Path(__file__).resolve().parents[1] / "data" / "floorplan" / "tiny.yaml"
    tiny = build_semantic_map(plan)
    map_h, edt_h = tiny.to_headers(tmp_path)
    cfg = tmp_path / "MCL_config.h"
    cfg.write_text(MCL_CONFIG_LIKE)
    back = import_map_headers(map_h, edt_h, mcl_config=cfg)
    assert back.sha256 == tiny.sha256
    assert back.config["MCL_origin_x"] == -0.95 and back.config["MAX_X"] == 24
    cfg.write_text(MCL_CONFIG_LIKE.replace("MAX_X 24", "MAX_X 25"))
    with pytest.raises(CHeaderError, match="MAX_X is 25 but the map arrays have 24"):
        import_map_headers(map_h, edt_h, mcl_config=cfg)
    cfg.write_text("#define MAX_X 24\n")
    with pytest.raises(CHeaderError, match="no numeric #define RESOLUTION"):
        import_map_headers(map_h, edt_h, mcl_config=cfg)
