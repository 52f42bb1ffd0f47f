"""Every kernel, bit for bit, on every case of the golden unit files (FORMAT.md §7)."""

from pathlib import Path

import numpy as np
import pytest

from onboard_model import kernels as K
from onboard_model.map import SemanticMap

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"


def _load(name):
    with np.load(GOLDEN / name) as d:
        return {k: np.array(d[k]) for k in d.files}


@pytest.fixture(scope="module")
def k():
    return K.MclConstants.from_map(SemanticMap.from_npz(GOLDEN / "map_lab.npz"))


@pytest.fixture(scope="module")
def u():
    return _load("units_scalar.npz")


@pytest.fixture(scope="module")
def loops():
    return _load("units_loops.npz")


def same_bits(got, want, what=""):
    got = np.ascontiguousarray(got)
    want = np.ascontiguousarray(want)
    assert got.shape == want.shape, (what, got.shape, want.shape)
    assert got.dtype == want.dtype, (what, got.dtype, want.dtype)
    if got.tobytes() != want.tobytes():
        flat_g = got.reshape(len(got), -1).view(np.uint8)
        flat_w = want.reshape(len(want), -1).view(np.uint8)
        bad = np.flatnonzero((flat_g != flat_w).any(axis=1))
        raise AssertionError(f"{what}: {bad.size} cases differ, first case {bad[0]}")


def test_constants_match_the_firmware(k):
    assert k.origin_x == np.float32(-9.94) and k.origin_y == np.float32(-7.688)
    assert k.resolution == np.float32(0.05)
    assert (k.max_x, k.max_y) == (371, 302)
    assert K.TWO_PI == np.float32(6.2831855)
    assert list(k.cls_val) == [2 ** (i + 1) for i in range(13)]


def test_sample_gaussian(u):
    out, after = K.sample_gaussian(u["sample_gaussian_sigma"], u["sample_gaussian_rng_before"])
    same_bits(out, u["sample_gaussian_out"], "sample_gaussian")
    same_bits(after, u["sample_gaussian_rng_after"], "sample_gaussian rng")


def test_world2map_and_map2world(k, u):
    w = u["world2map_in"]
    uu, vv = K.world2map(k, w[:, 0], w[:, 1])
    same_bits(np.stack([uu, vv, np.zeros_like(uu)], 1), u["world2map_out"], "world2map")
    m = u["map2world_in"]
    x, y = K.map2world(k, m[:, 0], m[:, 1])
    same_bits(np.stack([x, y, np.zeros_like(x)], 1), u["map2world_out"], "map2world")


def test_roundf_is_half_away_from_zero():
    x = np.array([0.5, 1.5, 2.5, -0.5, -2.5, 0.49999997, -0.3, 8388609.0], np.float32)
    want = np.array([1, 2, 3, -1, -3, 0, -0.0, 8388609.0], np.float32)
    same_bits(K.roundf(x), want, "roundf")


def test_is_valid_and_is_valid2D(k, u):
    v = u["is_valid_in"]
    same_bits(K.is_valid(k, v[:, 0], v[:, 1]), u["is_valid_out"], "is_valid")
    v2 = u["is_valid2D_in"]
    same_bits(K.is_valid2D(k, v2[:, 0], v2[:, 1]), u["is_valid2D_out"], "is_valid2D")


def test_wrap2pi(u):
    same_bits(K.wrap2pi(u["Wrap2Pi_in"]), u["Wrap2Pi_out"], "Wrap2Pi")


def test_backward_forward(u):
    same_bits(K.backward(u["backward_p1"], u["backward_p2"]), u["backward_out"], "backward")
    same_bits(K.forward(u["forward_p"], u["forward_cmd"]), u["forward_out"], "forward")


def test_sample_motion(u):
    out, after = K.sample_motion(
        u["sample_motion_p"], u["sample_motion_cmd"], u["sample_motion_rng_before"]
    )
    same_bits(out, u["sample_motion_out"], "sample_motion")
    same_bits(after, u["sample_motion_rng_after"], "sample_motion rng")


def test_init_uniform_one_particle(k, u):
    outs, states = [], []
    for s in u["init_uniform1_rng_before"]:
        p, after = K.init_uniform(k, 1, int(s))
        outs.append(p[0])
        states.append(after)
    same_bits(np.array(outs), u["init_uniform1_out"], "init_uniform")
    same_bits(np.array(states, np.uint32), u["init_uniform1_rng_after"], "init_uniform rng")


def test_scans(k, u):
    pts, mask = K.scan2XY(k, u["scan2XY_ranges"])
    same_bits(pts, u["scan2XY_scan"], "scan2XY")
    same_bits(mask, u["scan2XY_mask"], "scan2XY mask")
    line, lmask = K.mergeScans(k, u["mergeScans_ranges"])
    same_bits(line, u["mergeScans_line_scan"], "mergeScans")
    same_bits(lmask, u["mergeScans_mask"], "mergeScans mask")
    same_bits(K.scan2XYZ(k, u["scan2XYZ_ranges"]), u["scan2XYZ_grid"], "scan2XYZ")


def test_point_transforms(k, u):
    got = K.points2drone(
        k, u["points2drone_pose"], u["points2drone_point"], u["points2drone_c"], u["points2drone_s"]
    )
    same_bits(got, u["points2drone_out"], "points2drone")
    got = K.centerLidarPoints(u["centerLidarPoints_origin"], u["centerLidarPoints_point"])
    same_bits(got, u["centerLidarPoints_out"], "centerLidarPoints")
    same_bits(K.uv2camera(k, u["uv2camera_in"]), u["uv2camera_out"], "uv2camera")


def test_compute_weights(k, u):
    got = np.array(
        [
            K.compute_weights(
                k,
                u["compute_weights_particle"][i : i + 1],
                u["compute_weights_line_scan"][i],
                u["compute_weights_mask"][i],
            )[0]
            for i in range(len(u["compute_weights_out"]))
        ],
        dtype=np.float32,
    )
    same_bits(got, u["compute_weights_out"], "compute_weights")


def test_compute_average_range(u):
    got = K.compute_average_range(u["compute_average_range_box"], u["compute_average_range_grid"])
    same_bits(got, u["compute_average_range_out"], "compute_average_range")


def test_trace_detection(k, u):
    got = K.trace_detection(
        k,
        u["trace_detection_u"],
        u["trace_detection_v"],
        u["trace_detection_dx"],
        u["trace_detection_dy"],
        u["trace_detection_clsval"],
    )
    same_bits(got, u["trace_detection_out"], "trace_detection")


def test_compute_weights_semantic(k, u):
    grids, avgs, outs = [], [], []
    for i in range(len(u["cws_out"])):
        grid = K.scan2XYZ(k, u["cws_ranges"][i])
        prep = K.prepare_detections(k, grid, u["cws_detections"][i])
        avg = np.zeros(10, np.float32)
        avg[: prep.n] = prep.avg_ranges
        grids.append(grid)
        avgs.append(avg)
        outs.append(K.compute_weights_semantic(k, u["cws_particle"][i : i + 1], prep)[0])
    same_bits(np.array(grids), u["cws_grid"], "cws grid")
    same_bits(np.array(avgs), u["cws_avg_ranges"], "cws avg_ranges")
    same_bits(np.array(outs, np.float32), u["cws_out"], "compute_weights_semantic")


def test_predict(k, loops):
    for i in range(len(loops["predict_N100_cmd"])):
        p = loops["predict_N100_in"][i].copy()
        after, _ = K.predict(
            k, p, loops["predict_N100_cmd"][i], int(loops["predict_N100_rng_before"][i])
        )
        same_bits(p[None], loops["predict_N100_out"][i][None], f"predict case {i}")
        assert after == int(loops["predict_N100_rng_after"][i]), f"predict rng case {i}"


def test_predict_reinitialises_particles_that_leave_free_space(k, loops):
    reinit = 0
    for i in range(len(loops["predict_N100_cmd"])):
        p = loops["predict_N100_in"][i].copy()
        _, n = K.predict(
            k, p, loops["predict_N100_cmd"][i], int(loops["predict_N100_rng_before"][i])
        )
        reinit += n
    assert reinit > 0  # the unit set includes particles that leave the free space


def test_correct(k, loops):
    for i in range(len(loops["correct_N100_ranges"])):
        line, mask = K.mergeScans(k, loops["correct_N100_ranges"][i])
        same_bits(line[None], loops["correct_N100_line_scan"][i][None], f"line scan {i}")
        same_bits(mask[None], loops["correct_N100_mask"][i][None], f"mask {i}")
        p = loops["correct_N100_in"][i].copy()
        K.correct(k, p, line, mask)
        same_bits(p[None], loops["correct_N100_out"][i][None], f"correct case {i}")


def test_fuse(k, loops):
    for i in range(len(loops["fuse_N100_ranges"])):
        grid = K.scan2XYZ(k, loops["fuse_N100_ranges"][i])
        p = loops["fuse_N100_in"][i].copy()
        n = K.fuse(k, p, grid, loops["fuse_N100_detections"][i])
        assert n == int(loops["fuse_N100_detections"][i][0])
        same_bits(p[None], loops["fuse_N100_out"][i][None], f"fuse case {i}")


@pytest.mark.parametrize("n", [100, 4096])
def test_resample(n):
    r = _load("units_resample.npz")
    pre = f"resample_N{n}_"
    for i in range(len(r[pre + "in"])):
        cur = r[pre + "in"][i].copy()
        nxt = np.zeros_like(cur)
        swapped, after, src = K.resample(cur, nxt, int(r[pre + "rng_before"][i]))
        assert swapped == r[pre + "swapped"][i]
        assert after == r[pre + "rng_after"][i], f"rng case {i}"
        same_bits(cur[None], r[pre + "current_after"][i][None], f"current after, case {i}")
        same_bits(nxt[None], r[pre + "next_after"][i][None], f"next after, case {i}")
        np.testing.assert_array_equal(src, r[pre + "source_index"][i])


@pytest.mark.parametrize("n", [100, 4096])
def test_get_prediction(n):
    g = _load("units_get_prediction.npz")
    pre = f"get_prediction_N{n}_"
    for i in range(len(g[pre + "in"])):
        pred = np.array(K.get_prediction(g[pre + "in"][i]), dtype=np.float32)
        same_bits(pred[None], g[pre + "out"][i][None], f"get_prediction case {i}")
        assert K.sum_weights(g[pre + "in"][i]).tobytes() == g[pre + "sum_weights"][i].tobytes()


def test_sequential_sum_is_not_pairwise():
    # float32 sums in C order differ from numpy's pairwise sum: the kernel must use C order.
    w = np.full(4096, np.float32(0.1), dtype=np.float32)
    seq = np.float32(0)
    for v in w:
        seq = np.float32(seq + v)
    assert K.sum_weights(np.stack([w, w, w, w], 1)) == seq
    assert np.sum(w) != seq


def test_resample_without_resampling_normalises_by_max():
    # eff >= 1e11*N is only reachable with non-finite weights; then no draw and no swap.
    cur = np.ones((8, 4), np.float32)
    cur[:, 3] = 0.0
    nxt = np.zeros_like(cur)
    swapped, after, _ = K.resample(cur, nxt, 99)
    assert swapped == 0 and after == 99
    assert np.isnan(cur[:, 3]).all()


def test_compute_average_range_edge_cases():
    grid = np.zeros((64, 3), np.float32)
    grid[:, 0] = np.arange(1, 65, dtype=np.float32)  # range of cell i is i + 1
    boxes = np.array(
        [
            [0, 0, 10, 10],  # a single LUT cell -> -1
            [20, 0, 47, 0],  # columns 0..1 of row 0 -> (1 + 2) / 2
            [236, 0, 250, 27],  # max_u = 8: column 8 of row v is column 0 of row v+1
            [209, 189, 250, 200],  # u 7..8 at v = 7: ranges[63], then ranges[64] (UB) dropped
            [300, 60, 20, 5],  # inverted box: (-8) * (-1) cells, none visited -> 0 / 8
            [np.nan, 0, 1e30, 30],  # garbage: saturated, finishes
        ],
        np.float32,
    )
    out = K.compute_average_range(boxes, grid)
    assert out[0] == -1
    assert out[1] == np.float32(1.5)
    # u 8, v 0..1 -> cells 8, 16 (ranges 9 and 17) plus u = 8..8 only: (9 + 17) / 2
    assert out[2] == np.float32((np.float32(9) + np.float32(17)) / np.float32(2))
    # two beams visited, the one past the array is dropped: 64 / 1
    assert out[3] == np.float32(64)
    assert out[4] == 0
    assert np.isfinite(out[5])


class _TinyStream(K.DrawStream):
    """A draw stream that starts far too short, to exercise the resume-after-extend path."""

    def __init__(self, state, expected):
        super().__init__(state, 1)


def test_predict_and_init_resume_exactly_when_the_stream_runs_out(k, loops, u, monkeypatch):
    monkeypatch.setattr(K, "DrawStream", _TinyStream)
    for i in range(0, len(loops["predict_N100_cmd"]), 10):
        p = loops["predict_N100_in"][i].copy()
        after, _ = K.predict(
            k, p, loops["predict_N100_cmd"][i], int(loops["predict_N100_rng_before"][i])
        )
        same_bits(p[None], loops["predict_N100_out"][i][None], f"predict case {i}")
        assert after == int(loops["predict_N100_rng_after"][i])
    for i in range(0, 2000, 100):
        p, after = K.init_uniform(k, 1, int(u["init_uniform1_rng_before"][i]))
        same_bits(p, u["init_uniform1_out"][i][None], f"init case {i}")
        assert after == int(u["init_uniform1_rng_after"][i])


def test_init_uniform_refuses_a_map_without_free_space(k):
    import dataclasses

    blocked = dataclasses.replace(k, grid=np.zeros_like(k.grid))
    with pytest.raises(ValueError):
        K.init_uniform(blocked, 4, 13)


def _edge_floats():
    from hypothesis import strategies as st

    # map-coordinate values around the half-cell ties at both ends of both axes, plus anything
    base = st.sampled_from([-0.5, 0.5, 1.5, 300.5, 301.5, 302.5, 369.5, 370.5, 0.0, 150.5])
    ulps = st.integers(-3, 3)
    near = st.builds(lambda b, k: float(_nudge(np.float32(b), k)), base, ulps)
    return st.one_of(near, st.floats(-20, 400, width=32))


def _nudge(x, k):
    for _ in range(abs(k)):
        x = np.nextafter(x, np.float32(np.inf if k > 0 else -np.inf))
    return x


def test_is_valid_equals_world2map_then_is_valid2D(k):
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=300, deadline=None)
    @given(st.lists(st.tuples(_edge_floats(), _edge_floats()), min_size=1, max_size=64))
    def check(tuv):
        t = np.array(tuv, np.float32)
        # world points whose (x - ox)/res lands near the given map coordinates
        x = t[:, 0] * k.resolution + k.origin_x
        y = t[:, 1] * k.resolution + k.origin_y
        u, v = K.world2map(k, x, y)
        same_bits(K.is_valid(k, x, y), K.is_valid2D(k, u, v), "is_valid")

    check()


def test_strict_bounds_on_the_unrounded_coordinate():
    # correct() tests 0 < roundf(t) < 370 as 0.5 <= t < 369.5 (and likewise for v)
    t = np.concatenate(
        [
            _nudge(np.full(1, b, np.float32), kk)
            for b in (0.5, 369.5, 1.5, 301.5)
            for kk in range(-3, 4)
        ]
        + [np.linspace(-2, 372, 5001, dtype=np.float32)]
    )
    r = K.roundf(t)
    np.testing.assert_array_equal((r > 0) & (r < 370), (t >= 0.5) & (t < np.float32(369.5)))
    v = np.float32(302) - r
    np.testing.assert_array_equal((v > 0) & (v < 301), (t >= 1.5) & (t < np.float32(301.5)))
