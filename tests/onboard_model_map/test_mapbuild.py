"""Floor plan + YAML + annotations -> SemanticMap; geometry, validation, lab round trip."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from onboard_model.map import FREE_BIT, SemanticMap
from onboard_model.mapbuild import (
    MapBuildError,
    build_semantic_map,
    edt_from_obstacles,
    firmware_origin,
    load_annotations,
    load_floorplan,
    main,
    parse_annotations,
    ros_origin,
    write_floorplan,
)

DATA = Path(__file__).resolve().parents[1] / "data"
PLAN = DATA / "floorplan" / "tiny.yaml"
ANN = DATA / "floorplan" / "tiny_annotations.json"


@pytest.fixture(scope="module")
def tiny() -> SemanticMap:
    return build_semantic_map(PLAN, ANN)


def firmware_world2map(smap: SemanticMap, x: np.ndarray, y: np.ndarray):
    """The firmware's world2map in binary32 with roundf (half away from zero)."""
    f = np.float32
    res, ox, oy = f(smap.resolution), f(smap.origin_x), f(smap.origin_y)
    a = (x.astype(f) - ox) / res
    b = (y.astype(f) - oy) / res
    rnd = lambda t: np.sign(t) * np.floor(np.abs(t) + f(0.5))  # noqa: E731
    return rnd(a).astype(np.int64), (f(smap.max_y) - rnd(b)).astype(np.int64)


def test_classification_of_the_tiny_plan(tiny: SemanticMap) -> None:
    img = cv2.imread(str(PLAN.with_suffix(".pgm")), cv2.IMREAD_UNCHANGED)
    assert tiny.grid.shape == img.shape == (16, 24)
    assert np.array_equal(tiny.free, img == 254)
    plan = load_floorplan(PLAN)
    assert np.array_equal(plan.occupied, img == 0)
    assert plan.unknown[4, 4]  # the grey 128 pixel is between the thresholds
    assert np.array_equal(tiny.edt, edt_from_obstacles(img == 0))
    assert (tiny.edt == 0).sum() == (img == 0).sum()


def test_negated_rgb_png_gives_the_same_map(tiny: SemanticMap) -> None:
    other = build_semantic_map(DATA / "floorplan" / "tiny_negate.yaml", ANN)
    assert np.array_equal(other.grid, tiny.grid)
    assert np.array_equal(other.edt, tiny.edt)


def test_geometry_pixel_centres_map_to_their_cells(tiny: SemanticMap) -> None:
    # ROS: pixel (u, v) (v from the top) is centred at x0 + (u + .5) res, y0 + (H - v - .5) res.
    x0, y0, res = -1.0, -0.5, 0.1
    assert (tiny.origin_x, tiny.origin_y) == firmware_origin((x0, y0), res)
    assert tiny.origin_x == float(np.float32(-0.95))
    assert tiny.origin_y == float(np.float32(-0.55))
    v, u = np.mgrid[0:16, 0:24]
    x = x0 + (u + 0.5) * res
    y = y0 + (16 - v - 0.5) * res
    fu, fv = firmware_world2map(tiny, x, y)
    assert np.array_equal(fu, u) and np.array_equal(fv, v)
    hu, hv = tiny.world_to_cell(x, y)
    assert np.array_equal(hu, u) and np.array_equal(hv, v)
    cx, cy = tiny.cell_to_world(u, v)
    assert np.allclose(cx, x, atol=1e-6) and np.allclose(cy, y, atol=1e-6)


def test_top_row_and_the_row_below_the_grid(tiny: SemanticMap) -> None:
    # v = MAX_Y - roundf(...): v = 0 is the top image row; the band just below the image's
    # bottom edge maps to v = MAX_Y, one past the array, which is_valid rejects.
    x = np.array([0.0, 0.0, 0.0])
    y = np.array([1.05, -0.45, -0.55])  # top row centre, bottom row centre, below the image
    _, v = firmware_world2map(tiny, x, y)
    assert v.tolist() == [0, 15, 16]
    assert not tiny.in_bounds(np.zeros(1, int), np.array([16]))[0]


def test_origin_firmware_takes_the_yaml_origin_verbatim() -> None:
    m = build_semantic_map(PLAN, origin="firmware")
    assert (m.origin_x, m.origin_y) == (-1.0, -0.5)
    ros = build_semantic_map(PLAN)
    # the same pixel is half a cell further left and up in the verbatim convention
    assert np.isclose(ros.origin_x - m.origin_x, 0.05) and np.isclose(
        m.origin_y - ros.origin_y, 0.05
    )
    with pytest.raises(ValueError, match="origin"):
        build_semantic_map(PLAN, origin="centre")


def test_annotations_set_class_bits_on_free_cells_only(tiny: SemanticMap) -> None:
    table, door, sink, fridge = (tiny.class_id(n) for n in ("table", "door", "sink", "fridge"))
    assert np.argwhere(tiny.class_mask(table)).tolist() == [
        [v, u] for v in (7, 8, 9) for u in (5, 6, 7, 8)
    ]
    # the door box covers column 11, rows 6..9: rows 6 and 9 are wall, 7 and 8 the gap
    assert np.argwhere(tiny.class_mask(door)).tolist() == [[7, 11], [8, 11]]
    assert np.argwhere(tiny.class_mask(sink)).tolist() == [[11, 19], [11, 20], [12, 19], [12, 20]]
    fr = tiny.class_mask(fridge)
    assert fr.sum() == 13 and not fr[5, 16] and not fr[6, 16]  # unknown patch cells skipped
    sem = (tiny.grid >> 1) != 0
    assert not (sem & ~tiny.free).any()
    assert tiny.grid[7, 5] == FREE_BIT | (1 << (table + 1))


def test_annotations_on_all_cells_when_asked() -> None:
    m = build_semantic_map(PLAN, ANN, free_only=False)
    door = m.class_mask(m.class_id("door"))
    assert np.argwhere(door).tolist() == [[6, 11], [7, 11], [8, 11], [9, 11]]


def test_built_map_round_trips_through_npz(tiny: SemanticMap, tmp_path: Path) -> None:
    tiny.to_npz(tmp_path / "tiny.npz")
    back = SemanticMap.from_npz(tmp_path / "tiny.npz")
    assert np.array_equal(back.grid, tiny.grid) and np.array_equal(back.edt, tiny.edt)
    assert (back.resolution, back.origin_x, back.origin_y) == (
        tiny.resolution,
        tiny.origin_x,
        tiny.origin_y,
    )
    assert back.sha256 == tiny.sha256
    assert back.config["MAX_X"] == 24 and back.config["MAX_Y"] == 16


def test_lab_map_round_trips_through_a_floor_plan(tmp_path: Path) -> None:
    lab = SemanticMap.lab()
    yml = write_floorplan(lab, tmp_path, "lab")
    rebuilt = build_semantic_map(yml)
    assert np.array_equal(rebuilt.free, lab.free)
    assert np.array_equal(rebuilt.edt, lab.edt)  # the shipped EDT, rebuilt from the image
    assert (rebuilt.resolution, rebuilt.origin_x, rebuilt.origin_y) == (
        lab.resolution,
        lab.origin_x,
        lab.origin_y,
    )
    assert ros_origin(lab) == pytest.approx((-9.965, -7.663), abs=1e-6)


# ---- validation ------------------------------------------------------------------------


def write_yaml(tmp_path: Path, text: str, image: bool = True) -> Path:
    if image:
        shutil.copy(PLAN.with_suffix(".pgm"), tmp_path / "tiny.pgm")
    p = tmp_path / "m.yaml"
    p.write_text(text)
    return p


GOOD = "image: tiny.pgm\nresolution: 0.1\norigin: [-1.0, -0.5, 0.0]\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("resolution: 0.1\norigin: [0, 0, 0]\n", "missing key"),
        (GOOD + "ocupied_thresh: 0.6\n", "unknown key.*ocupied_thresh"),
        ("image: tiny.pgm\nresolution: -0.1\norigin: [0, 0, 0]\n", "resolution must be > 0"),
        ("image: tiny.pgm\nresolution: 0.1\norigin: [0, 0]\n", r"origin must be \[x, y, yaw\]"),
        ("image: tiny.pgm\nresolution: 0.1\norigin: [0, 0, 0.3]\n", "axis-aligned"),
        ("image: tiny.pgm\nresolution: fine\norigin: [0, 0, 0]\n", "must be a number"),
        (GOOD + "negate: 2\n", "negate must be 0 or 1"),
        (GOOD + "free_thresh: 0.7\n", "free_thresh < occupied_thresh"),
        (GOOD + "mode: raw\n", "mode 'raw' is not supported"),
        ("- just\n- a list\n", "expected a mapping"),
        ("image: [unclosed\n", "not valid YAML"),
    ],
)
def test_bad_yaml_is_rejected_clearly(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(MapBuildError, match=message):
        build_semantic_map(write_yaml(tmp_path, text))


def test_missing_files(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="map YAML not found"):
        build_semantic_map(tmp_path / "nope.yaml")
    with pytest.raises(FileNotFoundError, match="image .* not found"):
        build_semantic_map(write_yaml(tmp_path, GOOD, image=False))
    with pytest.raises(FileNotFoundError, match="annotations file not found"):
        build_semantic_map(PLAN, tmp_path / "nope.json")


def test_undecodable_image(tmp_path: Path) -> None:
    (tmp_path / "tiny.pgm").write_bytes(b"not an image at all")
    p = tmp_path / "m.yaml"
    p.write_text(GOOD)
    with pytest.raises(MapBuildError, match="cannot be decoded"):
        build_semantic_map(p)


def test_annotation_validation() -> None:
    names = SemanticMap.lab().class_names
    with pytest.raises(MapBuildError, match="unknown class 'lamp'"):
        parse_annotations([{"class": "lamp", "box": [0, 0, 1, 1]}], names)
    with pytest.raises(MapBuildError, match="class id 13 outside"):
        parse_annotations([{"class": 13, "box": [0, 0, 1, 1]}], names)
    with pytest.raises(MapBuildError, match="name or an integer"):
        parse_annotations([{"class": True, "box": [0, 0, 1, 1]}], names)
    with pytest.raises(MapBuildError, match=r"box must be \[x1, y1, x2, y2\]"):
        parse_annotations([{"class": "sink", "box": [0, 0, 1]}], names)
    with pytest.raises(MapBuildError, match="unknown key"):
        parse_annotations([{"class": "sink", "box": [0, 0, 1, 1], "colour": "red"}], names)
    with pytest.raises(MapBuildError, match="needs both"):
        parse_annotations([{"class": "sink"}], names)
    with pytest.raises(MapBuildError, match="expected a list"):
        parse_annotations({"boxes": []}, names)
    ok = parse_annotations({"annotations": [{"class": "SOFA", "box": [2, 3, 1, 0]}]}, names)
    assert ok[0].class_id == 8 and ok[0].box == (1.0, 0.0, 2.0, 3.0)


def test_box_outside_the_map_is_rejected(tmp_path: Path) -> None:
    p = tmp_path / "a.json"
    # the plan spans x in [-1.0, 1.4], y in [-0.5, 1.1]
    p.write_text(json.dumps([{"class": "sink", "box": [1.0, 0.0, 1.5, 0.5]}]))
    with pytest.raises(MapBuildError, match="outside the map"):
        build_semantic_map(PLAN, p)
    p.write_text(json.dumps([{"class": "sink", "box": [-1.0, -0.5, 1.4, 1.1]}]))
    full = build_semantic_map(PLAN, p)  # exactly the map's extent is allowed
    assert np.array_equal(full.class_mask(0), full.free)


def test_bad_json(tmp_path: Path) -> None:
    p = tmp_path / "a.json"
    p.write_text("[{")
    with pytest.raises(MapBuildError, match="not valid JSON"):
        load_annotations(p)


def test_module_cli_builds_npz_and_headers(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "tiny.npz"
    rc = main([str(PLAN), "-a", str(ANN), "-o", str(out), "--headers", str(tmp_path / "h")])
    assert rc == 0
    assert "24 x 16 cells" in capsys.readouterr().out
    built = SemanticMap.from_npz(out)
    assert np.array_equal(built.grid, build_semantic_map(PLAN, ANN).grid)
    assert (tmp_path / "h" / "map.h").is_file() and (tmp_path / "h" / "edt.h").is_file()
    assert main([str(tmp_path / "missing.yaml"), "-o", str(out)]) == 1
    assert "map YAML not found" in capsys.readouterr().err
