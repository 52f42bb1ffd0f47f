"""The EDT builder: exact Euclidean distances, the firmware's scaling, the shipped lab EDT."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from onboard_model.map import SemanticMap
from onboard_model.mapbuild import (
    edt_from_obstacles,
    occupied_from_edt,
    squared_distance_transform,
)

GOLDEN_MAP = Path(__file__).resolve().parents[1] / "data" / "golden" / "map_lab.npz"


@pytest.fixture(scope="module")
def lab() -> SemanticMap:
    return SemanticMap.from_npz(GOLDEN_MAP)


def brute_force_sq(obstacles: np.ndarray) -> np.ndarray:
    h, w = obstacles.shape
    vs, us = np.nonzero(obstacles)
    if vs.size == 0:
        return np.full((h, w), h * h + w * w, dtype=np.int64)
    gv, gu = np.mgrid[0:h, 0:w]
    d2 = (gv[..., None] - vs) ** 2 + (gu[..., None] - us) ** 2
    return d2.min(axis=-1).astype(np.int64)


@settings(max_examples=200, deadline=None)
@given(
    hnp.arrays(
        bool,
        st.tuples(st.integers(1, 14), st.integers(1, 14)),
        elements=st.booleans() | st.just(False),
    )
)
def test_squared_edt_equals_brute_force(obstacles: np.ndarray) -> None:
    assert np.array_equal(squared_distance_transform(obstacles), brute_force_sq(obstacles))


@settings(max_examples=100, deadline=None)
@given(
    hnp.arrays(bool, st.tuples(st.integers(1, 30), st.integers(1, 30))),
    st.integers(1, 12),
)
def test_limited_edt_is_exact_below_the_limit_and_clipped_above(
    obstacles: np.ndarray, limit: int
) -> None:
    cap = limit * limit
    # no obstacle at all means infinitely far: clipped to the cap
    expected = np.minimum(brute_force_sq(obstacles), cap)
    if not obstacles.any():
        expected[...] = cap
    assert np.array_equal(squared_distance_transform(obstacles, limit=limit), expected)


def test_sparse_obstacles_far_apart() -> None:
    # One obstacle: distances must be the plain Euclidean norm everywhere, also past 40 cells.
    obst = np.zeros((90, 130), dtype=bool)
    obst[17, 101] = True
    v, u = np.mgrid[0:90, 0:130]
    assert np.array_equal(squared_distance_transform(obst), (v - 17) ** 2 + (u - 101) ** 2)


def test_scaling_is_floor_of_255_d_over_40() -> None:
    # One obstacle at (0, 0): row 0 holds distances k, row 1 holds sqrt(1 + k²).
    ks = np.arange(0, 45)
    grid = np.zeros((2, 45), dtype=bool)
    grid[0, 0] = True
    edt = edt_from_obstacles(grid)
    for row, d in ((0, ks.astype(float)), (1, np.sqrt(1.0 + ks**2))):
        expected = np.floor(255.0 * np.minimum(d, 40.0) / 40.0).astype(np.uint8)
        assert np.array_equal(edt[row], expected)
    assert edt[0, 1] == 6 and edt[0, 2] == 12 and edt[0, 4] == 25  # floor, not round
    assert edt[0, 40] == 255 and edt[0, 39] == 248


def test_integer_scaling_agrees_with_float_formula_for_every_squared_distance() -> None:
    from onboard_model.mapbuild import _isqrt

    d2 = np.arange(0, 1700, dtype=np.int64)
    floats = np.floor(255.0 * np.minimum(np.sqrt(d2.astype(float)), 40.0) / 40.0)
    ints = np.minimum(_isqrt(np.minimum(d2, 1600) * 65025) // 40, 255)
    assert np.array_equal(ints, floats.astype(np.int64))


def test_matches_opencv_precise_distance_transform(lab: SemanticMap) -> None:
    obstacles = lab.edt == 0
    d2 = squared_distance_transform(obstacles)
    ref = cv2.distanceTransform((~obstacles).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    assert np.max(np.abs(np.sqrt(d2) - ref.astype(np.float64))) < 1e-4


def test_shipped_lab_edt_reproduced_exactly_from_its_obstacles(lab: SemanticMap) -> None:
    # The shipped EDT is 0 exactly on the walls (obstacles) and the builder, given those
    # cells, reproduces all 302 x 371 values: 0 differing cells.
    rebuilt = edt_from_obstacles(occupied_from_edt(lab.edt), 40)
    assert rebuilt.dtype == np.uint8
    assert int(np.count_nonzero(rebuilt != lab.edt)) == 0


def test_lab_walls_are_not_recoverable_from_the_grid_alone(lab: SemanticMap) -> None:
    # map.h has no occupied bit: walls and the unknown outside are both 0. Treating every
    # non-free cell as an obstacle gives a different EDT in 33200 cells (33007 of them
    # non-free, 193 free cells next to unknown areas); see docs/maps.md.
    nonfree = edt_from_obstacles(~lab.free, 40)
    diff = nonfree != lab.edt
    assert int(np.count_nonzero(diff)) == 33200
    assert int(np.count_nonzero(diff & lab.free)) == 193
    # the walls are a strict subset of the non-free cells
    occ = occupied_from_edt(lab.edt)
    assert not (occ & lab.free).any()
    assert int(occ.sum()) == 9575 and int((~lab.free).sum()) == 42582


def test_lab_class_bits_on_nonfree_cells(lab: SemanticMap) -> None:
    # FORMAT.md says class bits occur only on free cells; the shipped map has 75 cells with
    # class bits and no free bit (table 43, drawers 2, cabinet 32: on walls). The firmware
    # never reads them (rays stop at non-free cells), which is why the builder marks free
    # cells only.
    sem = (lab.grid >> 1) != 0
    on_nonfree = sem & ~lab.free
    assert int(on_nonfree.sum()) == 75
    assert bool(occupied_from_edt(lab.edt)[on_nonfree].all())
    counts = {lab.class_names[c]: int((lab.class_mask(c) & ~lab.free).sum()) for c in range(13)}
    assert {k: v for k, v in counts.items() if v} == {"table": 43, "drawers": 2, "cabinet": 32}


def test_trunc_dist_is_a_parameter() -> None:
    obst = np.zeros((1, 30), dtype=bool)
    obst[0, 0] = True
    edt = edt_from_obstacles(obst, trunc_dist=10)
    assert edt[0, 10] == 255 and edt[0, 29] == 255
    assert edt[0, 5] == 127  # floor(255 * 5 / 10)
    with pytest.raises(ValueError):
        edt_from_obstacles(obst, trunc_dist=0)
