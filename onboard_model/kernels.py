"""Bit-exact kernels of the firmware's MCL (MCL_utils.c and get_prediction in smcl.c).

Every function reproduces the C's binary32 arithmetic operation by operation (FORMAT.md §8):
the same order of operations, the same promotions to double where the C promotes, C's (int)
truncations and roundf's half-away-from-zero rounding.

Division of labour, one implementation per kernel:

* transcendental functions (sinf, cosf, tanf, expf, atan2f, powf) are evaluated vectorised
  over all particles by :mod:`onboard_model.crmath`, before or after the loops that need them
  (the C only ever needs them of values known before the loop: a particle's heading, a
  per-particle exponent);
* arithmetic that is inherently sequential (the firmware's running float32 sums, the
  rejection loop of ``init_uniform`` inside ``predict``, resample's while loop, the ray march
  of ``trace_detection``) and the per-particle beam lookups of ``correct`` and ``fuse`` run
  in numba-compiled loops over all particles (``cache=True``, ``error_model="numpy"`` so
  that a float division by zero gives inf/NaN as in C); the small per-element kernels
  (scan geometry, transforms) are plain numpy binary32 expressions;
* random numbers come from :mod:`onboard_model.lcg`: a stream of draws is generated
  vectorised with jump-ahead and the loops consume it by index, so the RNG sequence is exactly
  the firmware's whatever the number of rejections.

Arrays: particles are (N, 4) float32 (x, y, theta, w), C-contiguous; a pose is (x, y, theta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from . import lcg
from .crmath import atan2f, cosf, expf, powf, sinf, tanf

__all__ = [
    "MclConstants",
    "roundf",
    "world2map",
    "map2world",
    "is_valid",
    "is_valid2D",
    "wrap2pi",
    "backward",
    "forward",
    "sample_gaussian",
    "sample_motion",
    "init_uniform",
    "predict",
    "scan2XY",
    "mergeScans",
    "scan2XYZ",
    "points2drone",
    "centerLidarPoints",
    "uv2camera",
    "compute_weights",
    "correct",
    "compute_average_range",
    "trace_detection",
    "prepare_detections",
    "compute_weights_semantic",
    "fuse",
    "resample",
    "get_prediction",
    "sum_weights",
    "DrawStream",
]

F32 = np.float32
JIT = {"cache": True, "error_model": "numpy", "nogil": True}

# Firmware constants (MCL_config.h / MCL_types.h); binary32 where the C literal is a float.
MATH_PI = F32(3.141592654)
TWO_PI = F32(2) * MATH_PI  # C: 2 * MATH_PI, an int times a float: 6.2831855f
MIN_SCAN_RANGE = F32(0.01)
MAX_SCAN_RANGE = F32(4.0)
TRACE_TH = 180
LUT_OFFSET = F32(20.0)
LUT_BLOCK = F32(27.0)
FUSE_SIGMA = F32(10.0)
LIKELIHOOD_PRECOMPUTE = F32(0.14104739587)
EFF_COEFF = F32(100000000000.0)
MIN_HEIGHT = F32(0.5)
MAX_HEIGHT = F32(1.3)
TRIGGER_DIST = F32(0.1)
TRIGGER_ANG = F32(0.1)
MASK_TH = 12
MAX_DETECT_NUM = 10
SEMANTIC_DATA_SIZE = 6
# Sensor mounting origins (x, y, theta) of the front, right, back and left ToF, in that order.
ORIGINS = np.array(
    [[0.015, 0.0, 0.0], [0.0, -0.015, -1.570796], [-0.015, 0.0, 3.141592], [0.0, 0.015, 1.570796]],
    dtype=F32,
)
#: Offsets of the four 8-range rows that mergeScans reads (front middle row v=4, right, back,
#: left) in the 88 ranges of a scan row.
MERGE_OFFSETS = (32, 64, 72, 80)
DEFAULT_ANGLES = np.array(
    [0.39269908, 0.28049934, 0.16829961, 0.05609987, -0.05609987, -0.16829961, -0.28049934,
     -0.39269908], dtype=F32,
)  # fmt: skip
DEFAULT_CONF_TH = np.array(
    [0.5, 0.6, 0.5, 0.6, 0.6, 1.0, 0.6, 0.5, 0.7, 0.6, 1.0, 0.4, 1.0], dtype=F32
)
DEFAULT_LOC_CLASSES = np.array([1, 1, 1, 1, 1, 0, 0, 1, 1, 1, 0, 1, 0], dtype=np.int8)
DEFAULT_K_INV = (0.00170269, 0.0, -0.20700302, 0.0, 0.0016986, -0.14943851, 0.0, 0.0, 1.0)


@dataclass(frozen=True, eq=False)
class MclConstants:
    """Everything the kernels read besides particles and measurements (all read-only)."""

    grid: np.ndarray  # uint16 (MAX_Y, MAX_X), C-contiguous
    edt: np.ndarray  # uint8, same shape
    origin_x: np.float32
    origin_y: np.float32
    resolution: np.float32
    max_x: int
    max_y: int
    angles: np.ndarray  # float32 (8,)
    tan_angles: np.ndarray  # correctly rounded tanf(angles)
    conf_th: np.ndarray  # float32 (13,)
    loc_classes: np.ndarray  # int8 (13,)
    cls_val: np.ndarray  # int32 (13,): (int)powf(2, l + 1)
    k_inv: np.ndarray  # float32 (9,)
    origin_cs: np.ndarray  # float32 (4, 2): cosf, sinf of the mounting angles

    @property
    def max_y_f(self) -> np.float32:
        return F32(self.max_y)

    @property
    def br_u(self) -> np.float32:
        return F32(self.max_x - 1)

    @property
    def br_v(self) -> np.float32:
        return F32(self.max_y - 1)

    @classmethod
    def from_map(cls, semantic_map) -> MclConstants:
        """Build from a :class:`onboard_model.map.SemanticMap` (only its attributes are read)."""
        angles = (
            DEFAULT_ANGLES if semantic_map.angles is None else np.asarray(semantic_map.angles, F32)
        )
        conf_th = (
            DEFAULT_CONF_TH
            if semantic_map.conf_th is None
            else np.asarray(semantic_map.conf_th, F32)
        )
        loc = (
            DEFAULT_LOC_CLASSES
            if semantic_map.loc_classes is None
            else np.asarray(semantic_map.loc_classes, np.int8)
        )
        k_inv = np.asarray((semantic_map.config or {}).get("k_inv", DEFAULT_K_INV), dtype=F32)
        labels = np.arange(len(conf_th), dtype=F32) + F32(1)
        cls_val = powf(F32(2), labels).astype(np.int32)
        origin_cs = np.stack([cosf(ORIGINS[:, 2]), sinf(ORIGINS[:, 2])], axis=1)
        return cls(
            grid=np.ascontiguousarray(semantic_map.grid, dtype=np.uint16),
            edt=np.ascontiguousarray(semantic_map.edt, dtype=np.uint8),
            origin_x=F32(semantic_map.origin_x),
            origin_y=F32(semantic_map.origin_y),
            resolution=F32(semantic_map.resolution),
            max_x=int(semantic_map.max_x),
            max_y=int(semantic_map.max_y),
            angles=angles,
            tan_angles=tanf(angles),
            conf_th=conf_th,
            loc_classes=loc,
            cls_val=cls_val,
            k_inv=k_inv,
            origin_cs=origin_cs.astype(F32),
        )

    def geo(self) -> tuple:
        """The scalar geometry tuple the compiled loops take."""
        return (self.origin_x, self.origin_y, self.resolution, self.max_y_f, self.br_u, self.br_v)


# ---------------------------------------------------------------------------------------
# compiled scalar helpers (inlined into the loops)


@njit(inline="always", **JIT)
def _roundf(x):
    # roundf: half away from zero. |x| + 0.5 is exact in binary64 for any binary32 x.
    d = np.float64(x)
    return np.float32(math.copysign(np.floor(abs(d) + 0.5), d))


@njit(inline="always", **JIT)
def _w2m(x, y, ox, oy, res, maxy):
    u = _roundf((x - ox) / res)
    v = maxy - _roundf((y - oy) / res)
    return u, v


@njit(inline="always", **JIT)
def _free(grid, u, v, bru, brv):
    # The C tests the bounds, then indexes with the rounded values and tests bit 0 of the
    # value narrowed to uint8 (bit 0 is unaffected). NaN passes the C bounds test and then
    # indexes with an undefined value; the model calls NaN invalid.
    if u > bru or u < 0 or v > brv or v < 0:
        return False
    if u != u or v != v:
        return False
    return (grid[np.int64(_roundf(v)), np.int64(_roundf(u))] & 1) != 0


@njit(inline="always", **JIT)
def _valid_pose(grid, x, y, geo):
    """is_valid(pose): world2map, the inclusive bounds test, bit 0 of the cell.

    Written on the unrounded t = (x - ox)/res: with roundf half away from zero,
    0 <= roundf(tu) <= MAX_X-1 exactly when -0.5 < tu < MAX_X-1 + 0.5, and
    0 <= MAX_Y - roundf(tv) <= MAX_Y-1 exactly when MAX_Y - (MAX_Y-1) - 0.5 <= tv < MAX_Y + 0.5;
    inside, roundf(t) is floor(t + 0.5) (exact in binary64; -0 for t in (-0.5, 0) is index 0).
    NaN fails the test (the C would index with an undefined value).
    """
    ox, oy, res, maxy, bru, brv = geo
    half = np.float32(0.5)
    tu = (x - ox) / res
    tv = (y - oy) / res
    if not (tu > -half and tu < bru + half and tv >= (maxy - brv) - half and tv < maxy + half):
        return False
    iu = np.int64(np.float64(tu) + 0.5)
    iv = np.int64(maxy) - np.int64(np.float64(tv) + 0.5)
    return (grid[iv, iu] & 1) != 0


@njit(inline="always", **JIT)
def _wrap2pi(a):
    pi = np.float32(3.141592654)
    two_pi = np.float32(6.2831855)
    if not math.isfinite(a):  # the C would loop forever on +-inf
        return a
    while a < -pi:
        a += two_pi
    while a > pi:
        a -= two_pi
    return a


@njit(inline="always", **JIT)
def _val(state):
    # generate_random_float's value of a state (lcg.value_of, for the compiled loops).
    return np.float32((state >> 16) & 0x7FFF) * np.float32(1.0 / 32768.0)


@njit(inline="always", **JIT)
def _gauss(sigma, draws, pos):
    two = np.float32(2.0)
    acc = np.float32(0.0)
    for k in range(12):
        acc += ((two * sigma) * _val(draws[pos + k])) - sigma
    return acc * np.float32(0.5)


@njit(inline="always", **JIT)
def _motion_noise(sig, draws, pos):
    # sample_gaussian for f, s and r, in that order (12 draws each)
    return (
        _gauss(sig[0], draws, pos),
        _gauss(sig[1], draws, pos + 12),
        _gauss(sig[2], draws, pos + 24),
    )


# ---------------------------------------------------------------------------------------
# random draws


class DrawStream:
    """Pre-generated LCG states (jump-ahead, vectorised) consumed by index by the compiled
    loops, which take each state's value; regenerated (longer) when exhausted."""

    def __init__(self, state: int, expected: int) -> None:
        self.start_state = int(state)
        self.values = lcg.stream_states(self.start_state, max(int(expected), 64))

    def extend(self) -> None:
        self.values = lcg.stream_states(self.start_state, 2 * self.values.size)

    def state_after(self, consumed: int) -> int:
        return lcg.jump(self.start_state, consumed)


# ---------------------------------------------------------------------------------------
# per-element kernels (vectorised over arrays)


@njit(**JIT)
def _roundf_arr(x):
    out = np.empty_like(x)
    for i in range(x.size):
        out.flat[i] = _roundf(x.flat[i])
    return out


def roundf(x) -> np.ndarray:
    """C roundf on binary32 arrays (half away from zero)."""
    a = np.ascontiguousarray(x, dtype=F32)
    return _roundf_arr(a.reshape(-1)).reshape(a.shape)


def world2map(k: MclConstants, x, y) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) = (roundf((x - ox)/res), MAX_Y - roundf((y - oy)/res)), binary32."""
    x = np.asarray(x, F32)
    y = np.asarray(y, F32)
    u = roundf((x - k.origin_x) / k.resolution)
    v = k.max_y_f - roundf((y - k.origin_y) / k.resolution)
    return u, v


def map2world(k: MclConstants, u, v) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) = (u*res + ox, (MAX_Y - v)*res + oy), binary32."""
    u = np.asarray(u, F32)
    v = np.asarray(v, F32)
    return u * k.resolution + k.origin_x, (k.max_y_f - v) * k.resolution + k.origin_y


@njit(**JIT)
def _free_arr(grid, u, v, bru, brv):
    out = np.empty(u.size, dtype=np.uint8)
    for i in range(u.size):
        out[i] = 1 if _free(grid, u[i], v[i], bru, brv) else 0
    return out


def is_valid2D(k: MclConstants, u, v) -> np.ndarray:
    """1 where the raw (unrounded) map point is inside [0, MAX-1] and its rounded cell is free."""
    u = np.ascontiguousarray(u, F32).reshape(-1)
    v = np.ascontiguousarray(v, F32).reshape(-1)
    return _free_arr(k.grid, u, v, k.br_u, k.br_v)


@njit(**JIT)
def _valid_pose_arr(grid, x, y, geo):
    out = np.empty(x.size, dtype=np.uint8)
    for i in range(x.size):
        out[i] = 1 if _valid_pose(grid, x[i], y[i], geo) else 0
    return out


def is_valid(k: MclConstants, x, y) -> np.ndarray:
    """1 where the world point's world2map cell is inside the map and free."""
    x = np.ascontiguousarray(x, F32).reshape(-1)
    y = np.ascontiguousarray(y, F32).reshape(-1)
    return _valid_pose_arr(k.grid, x, y, k.geo())


@njit(**JIT)
def _wrap_arr(a):
    out = np.empty_like(a)
    for i in range(a.size):
        out[i] = _wrap2pi(a[i])
    return out


def wrap2pi(a) -> np.ndarray:
    """Wrap2Pi: add/subtract 2*MATH_PI (6.2831855f) in loops, no fmod."""
    arr = np.ascontiguousarray(a, F32)
    return _wrap_arr(arr.reshape(-1)).reshape(arr.shape)


def backward(p1, p2) -> np.ndarray:
    """Odometry command (f, s, r) from pose p1 to pose p2 ((..., 3) float32)."""
    p1 = np.asarray(p1, F32)
    p2 = np.asarray(p2, F32)
    dx = p2[..., 0] - p1[..., 0]
    dy = p2[..., 1] - p1[..., 1]
    dtheta = p2[..., 2] - p1[..., 2]
    a = cosf(p1[..., 2])
    b = sinf(p1[..., 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        f = (dx * a + dy * b) / (a * a + b * b)
        s = (dy - f * b) / a
    return np.stack([f, s, dtheta], axis=-1).astype(F32)


@njit(**JIT)
def _forward_arr(p, cmd, a, b, out):
    for i in range(p.shape[0]):
        out[i, 0] = (p[i, 0] + cmd[i, 0] * a[i]) - cmd[i, 1] * b[i]
        out[i, 1] = (p[i, 1] + cmd[i, 0] * b[i]) + cmd[i, 1] * a[i]
        out[i, 2] = _wrap2pi(cmd[i, 2] + p[i, 2])


def forward(p, cmd) -> np.ndarray:
    """Apply command (f, s, r) to pose p: rows of (..., 3) float32, broadcast together."""
    p, cmd = np.broadcast_arrays(np.asarray(p, F32), np.asarray(cmd, F32))
    shape = p.shape
    p = np.ascontiguousarray(p.reshape(-1, 3))
    cmd = np.ascontiguousarray(cmd.reshape(-1, 3))
    out = np.empty_like(p)
    _forward_arr(p, cmd, cosf(p[:, 2]), sinf(p[:, 2]), out)
    return out.reshape(shape)


@njit(**JIT)
def _gauss_rows(sigma, draws):
    out = np.empty(sigma.size, dtype=np.float32)
    for i in range(sigma.size):
        out[i] = _gauss(sigma[i], draws[i], 0)
    return out


def sample_gaussian(sigma, states) -> tuple[np.ndarray, np.ndarray]:
    """sample_gaussian(sigma) from each RNG state: returns (sample, state after 12 draws)."""
    sigma = np.ascontiguousarray(sigma, F32).reshape(-1)
    st = lcg.stream_states(np.asarray(states, np.uint32).reshape(-1), 12)
    return _gauss_rows(sigma, st), st[:, -1]


def _odom_sigma(cmd: np.ndarray) -> np.ndarray:
    # C: ODOM_SIGMA*fabs(cmd) in double, narrowed to float: equal to the binary32 product.
    return (np.abs(cmd.astype(np.float64)) * 0.5).astype(F32)


@njit(**JIT)
def _motion_rows(p, cmd, sig, a, b, draws, out):
    for i in range(p.shape[0]):
        gf, gs, gr = _motion_noise(sig[i], draws[i], 0)
        u1 = cmd[i, 0] - gf
        u2 = cmd[i, 1] - gs
        u3 = cmd[i, 2] - gr
        out[i, 0] = (p[i, 0] + u1 * a[i]) - u2 * b[i]
        out[i, 1] = (p[i, 1] + u1 * b[i]) + u2 * a[i]
        out[i, 2] = _wrap2pi(u3 + p[i, 2])


def sample_motion(p, cmd, states) -> tuple[np.ndarray, np.ndarray]:
    """sample_motion for rows of poses/commands, each from its own RNG state (36 draws)."""
    p = np.ascontiguousarray(p, F32).reshape(-1, 3)
    cmd = np.ascontiguousarray(np.broadcast_to(np.asarray(cmd, F32), p.shape))
    st = lcg.stream_states(np.asarray(states, np.uint32).reshape(-1), 36)
    out = np.empty_like(p)
    _motion_rows(p, cmd, _odom_sigma(cmd), cosf(p[:, 2]), sinf(p[:, 2]), st, out)
    return out, st[:, -1]


# ---------------------------------------------------------------------------------------
# init_uniform and predict (sequential in the RNG: compiled loops over a draw stream)


def _uniform_box(k: MclConstants) -> tuple:
    tlx, tly = map2world(k, F32(0), F32(0))
    brx, bry = map2world(k, k.br_u, k.br_v)
    return F32(tlx), F32(tly), F32(brx - tlx), F32(bry - tly)


@njit(inline="always", **JIT)
def _candidate(grid, geo, box, draws, pos):
    """One init_uniform candidate from draws pos, pos+1: (valid, x, y)."""
    tlx, tly, spanx, spany = box
    x = _val(draws[pos]) * spanx + tlx
    y = _val(draws[pos + 1]) * spany + tly
    return _valid_pose(grid, x, y, geo), x, y


@njit(**JIT)
def _init_uniform_loop(out, start, grid, geo, box, draws, pos):
    pi = np.float32(3.141592654)
    i = start
    n = out.shape[0]
    while i < n:
        if pos + 3 > draws.size:
            return i, pos
        ok, x, y = _candidate(grid, geo, box, draws, pos)
        pos += 2
        if ok:
            out[i, 0] = x
            out[i, 1] = y
            out[i, 2] = ((_val(draws[pos]) * np.float32(2.0)) * pi) - pi
            out[i, 3] = np.float32(1.0)
            pos += 1
            i += 1
    return n, pos


def init_uniform(k: MclConstants, n: int, state: int) -> tuple[np.ndarray, int]:
    """init_uniform(particles, n) from RNG ``state``: returns ((n, 4) float32, state after)."""
    out = np.empty((n, 4), dtype=F32)
    if n and not (k.grid & 1).any():
        raise ValueError("the map has no free cell: init_uniform would never terminate")
    free_share = max(float(np.mean(k.grid & 1)), 0.05)
    stream = DrawStream(state, int(n * (2 / free_share + 1) * 1.2) + 64)
    i, pos = 0, 0
    while True:
        i, pos = _init_uniform_loop(out, i, k.grid, k.geo(), _uniform_box(k), stream.values, pos)
        if i == n:
            return out, stream.state_after(pos)
        stream.extend()


@njit(**JIT)
def _predict_loop(P, a, b, cmd, sig, grid, geo, box, draws, pos, start, reinit):
    pi = np.float32(3.141592654)
    n = P.shape[0]
    for i in range(start, n):
        if pos + 36 > draws.size:
            return i, pos, 0, reinit
        p0 = pos
        gf, gs, gr = _motion_noise(sig, draws, pos)
        u1 = cmd[0] - gf
        u2 = cmd[1] - gs
        u3 = cmd[2] - gr
        pos += 36
        x = (P[i, 0] + u1 * a[i]) - u2 * b[i]
        y = (P[i, 1] + u1 * b[i]) + u2 * a[i]
        th = _wrap2pi(u3 + P[i, 2])
        if _valid_pose(grid, x, y, geo):
            P[i, 0] = x
            P[i, 1] = y
            P[i, 2] = th
            continue
        # init_uniform(&particle, 1): draw candidates until one is valid.
        while True:
            if pos + 3 > draws.size:
                return i, p0, 0, reinit  # particle untouched: the caller extends, resumes here
            ok, cx, cy = _candidate(grid, geo, box, draws, pos)
            pos += 2
            if ok:
                P[i, 0] = cx
                P[i, 1] = cy
                P[i, 2] = ((_val(draws[pos]) * np.float32(2.0)) * pi) - pi
                P[i, 3] = np.float32(1.0)
                pos += 1
                reinit += 1
                break
    return n, pos, 1, reinit


def _trig(particles: np.ndarray, trig) -> tuple[np.ndarray, np.ndarray]:
    """(cosf, sinf) of the headings, or the caller's precomputed pair of the same values."""
    if trig is None:
        return cosf(particles[:, 2]), sinf(particles[:, 2])
    return trig


def predict(k: MclConstants, particles: np.ndarray, cmd, state: int, trig=None) -> tuple[int, int]:
    """predict(particles, cmd) in place. Returns (RNG state after, number re-initialised).

    ``trig``: optional (cosf, sinf) of the headings before the call (saves recomputing)."""
    cmd = np.asarray(cmd, F32).reshape(3)
    n = particles.shape[0]
    a, b = _trig(particles, trig)
    stream = DrawStream(state, 36 * n + 256)
    i, pos, reinit = 0, 0, 0
    geo, box, sig = k.geo(), _uniform_box(k), _odom_sigma(cmd)
    while True:
        i, pos, done, reinit = _predict_loop(
            particles, a, b, cmd, sig, k.grid, geo, box, stream.values, pos, i, reinit
        )
        if done:
            break
        stream.extend()
    return stream.state_after(pos), int(reinit)


# ---------------------------------------------------------------------------------------
# scans


def scan2XY(k: MclConstants, ranges) -> tuple[np.ndarray, np.ndarray]:
    """(..., 8) ranges -> points (..., 8, 3) (x, tanf(angle)*x, 1) and mask (..., 8) uint8."""
    x = np.asarray(ranges, F32)
    pts = np.empty(x.shape + (3,), dtype=F32)
    pts[..., 0] = x
    pts[..., 1] = k.tan_angles * x
    pts[..., 2] = F32(1.0)
    mask = ((x <= MIN_SCAN_RANGE) | (x > MAX_SCAN_RANGE)).astype(np.uint8)
    return pts, mask


def centerLidarPoints(origin, point, cs=None) -> np.ndarray:
    """Sensor frame -> drone frame: x = (c*px - s*py) + ox, y = (s*px + c*py) + oy, 1."""
    origin = np.asarray(origin, F32)
    point = np.asarray(point, F32)
    if cs is None:
        c, s = cosf(origin[..., 2]), sinf(origin[..., 2])
    else:
        c, s = cs
    out = np.empty(np.broadcast_shapes(origin.shape, point.shape), dtype=F32)
    out[..., 0] = (c * point[..., 0] - s * point[..., 1]) + origin[..., 0]
    out[..., 1] = (s * point[..., 0] + c * point[..., 1]) + origin[..., 1]
    out[..., 2] = F32(1.0)
    return out


_MERGE_INDEX = np.concatenate([np.arange(o, o + 8) for o in MERGE_OFFSETS])


def mergeScans(k: MclConstants, ranges88) -> tuple[np.ndarray, np.ndarray]:
    """88 ranges -> line scan (..., 32, 3) and mask (..., 32): front middle row, right, back, left."""
    r = np.asarray(ranges88, F32)
    lead = r.shape[:-1]
    pts, mask = scan2XY(k, r[..., _MERGE_INDEX].reshape(lead + (4, 8)))
    cs = (k.origin_cs[:, 0:1], k.origin_cs[:, 1:2])  # per sensor, broadcast over its 8 beams
    line = centerLidarPoints(ORIGINS[:, None, :], pts, cs)
    return line.reshape(lead + (32, 3)), mask.reshape(lead + (32,))


def scan2XYZ(k: MclConstants, ranges64) -> np.ndarray:
    """Front 8x8 ranges (..., 64) -> grid (..., 64, 3): index v*8+h -> (x, tan(a[h])x, tan(a[7-v])x)."""
    x = np.asarray(ranges64, F32)
    xs = x.reshape(x.shape[:-1] + (8, 8))
    out = np.empty(x.shape[:-1] + (8, 8, 3), dtype=F32)
    out[..., 0] = xs
    out[..., 1] = k.tan_angles[None, :] * xs
    out[..., 2] = k.tan_angles[::-1, None] * xs
    return out.reshape(x.shape[:-1] + (64, 3))


def points2drone(k: MclConstants, pose, point, c, s) -> np.ndarray:
    """Drone-frame point -> map cell (u, v, 0) for a pose with precomputed c, s."""
    pose = np.asarray(pose, F32)
    point = np.asarray(point, F32)
    x = (c * point[..., 0] - s * point[..., 1]) + pose[..., 0]
    y = (s * point[..., 0] + c * point[..., 1]) + pose[..., 1]
    u, v = world2map(k, x, y)
    return np.stack([u, v, np.zeros_like(u)], axis=-1)


def uv2camera(k: MclConstants, uv) -> np.ndarray:
    """Pixel (u, v, .) -> camera direction (1, -x, 1), x = (u*k1 + v*k2 + k3) / (u*k7 + v*k8 + k9)."""
    uv = np.asarray(uv, F32)
    ki = k.k_inv
    x = (uv[..., 0] * ki[0] + uv[..., 1] * ki[1]) + ki[2]
    z = (uv[..., 0] * ki[6] + uv[..., 1] * ki[7]) + ki[8]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = x / z
    out = np.empty(uv.shape[:-1] + (3,), dtype=F32)
    out[..., 0] = F32(1.0)
    out[..., 1] = F32(-1.0) * x
    out[..., 2] = F32(1.0)
    return out


# ---------------------------------------------------------------------------------------
# correct


@njit(**JIT)
def _weights_exponent(P, c, s, line, mask, edt, geo):
    ox, oy, res, maxy, bru, brv = geo
    # The unmasked points (mask != 1), in order.
    keep = np.empty(line.shape[0], dtype=np.int64)
    m = 0
    for j in range(line.shape[0]):
        if mask[j] != 1:
            keep[m] = j
            m += 1
    px = np.empty(m, dtype=np.float32)
    py = np.empty(m, dtype=np.float32)
    for q in range(m):
        px[q] = line[keep[q], 0]
        py[q] = line[keep[q], 1]
    # world2map and the strict bounds test (0 < roundf(t) < MAX-1), written on the unrounded
    # t = (x - ox)/res: with roundf half away from zero, 1 <= roundf(t) <= B-1 exactly when
    # 0.5 <= t < B - 0.5; inside, roundf(t) = floor(t + 0.5) (exact in binary64).
    # v = MAX_Y - roundf(tv), so 0 < v < brv when MAX_Y - brv + 0.5 <= tv < MAX_Y - 0.5.
    half = np.float32(0.5)
    u_lo = half
    u_hi = bru - half
    v_lo = (maxy - brv) + half
    v_hi = maxy - half
    maxy_i = np.int64(maxy)
    n = P.shape[0]
    out = np.empty(n, dtype=np.float32)
    for i in range(n):
        ci = c[i]
        si = s[i]
        xi = P[i, 0]
        yi = P[i, 1]
        total = 0
        valid = 0
        for q in range(m):
            x = (ci * px[q] - si * py[q]) + xi
            y = (si * px[q] + ci * py[q]) + yi
            tu = (x - ox) / res
            tv = (y - oy) / res
            if tu >= u_lo and tu < u_hi and tv >= v_lo and tv < v_hi:
                iu = np.int64(np.float64(tu) + 0.5)
                iv = maxy_i - np.int64(np.float64(tv) + 0.5)
                d = np.int64(edt[iv, iu])
                total += d * d
                valid += 1
        non_valid = m - valid
        # total_dist is a uint32 in C (at most 32 * 255^2: no wrap)
        tf = ((np.float32(total) * np.float32(40.0)) * np.float32(40.0)) / np.float32(4161600.0)
        tf += (np.float32(non_valid) * np.float32(5.0)) * np.float32(5.0)
        out[i] = (np.float32(-0.5) * tf) / np.float32(valid + non_valid)
    return out


def compute_weights(k: MclConstants, particles, line_scan, mask, trig=None) -> np.ndarray:
    """Likelihood of the line scan for each particle ((N, 4) -> (N,) float32)."""
    P = np.ascontiguousarray(particles, F32).reshape(-1, 4)
    line = np.ascontiguousarray(line_scan, F32)
    m = np.ascontiguousarray(mask, np.uint8)
    c, s = _trig(P, trig)
    e = _weights_exponent(P, c, s, line, m, k.edt, k.geo())
    return LIKELIHOOD_PRECOMPUTE * expf(e)


def correct(k: MclConstants, particles: np.ndarray, line_scan, mask, trig=None) -> None:
    """correct(): w *= compute_weights, in place."""
    particles[:, 3] *= compute_weights(k, particles, line_scan, mask, trig)


# ---------------------------------------------------------------------------------------
# fuse


@njit(inline="always", **JIT)
def _trunc_int(x):
    # C (int) of a float: truncation toward zero. Out of int range or NaN is UB in C; the
    # model saturates (NaN -> 0) so that garbage boxes cannot make it loop for ages.
    if x != x:
        return 0
    if x >= np.float32(2147483647.0):
        return 2147483647
    if x <= np.float32(-2147483648.0):
        return -2147483648
    return int(x)


@njit(inline="always", **JIT)
def _average_range(box, grid_pts):
    ranges = np.empty(64, dtype=np.float32)
    for i in range(64):
        px = grid_pts[i, 0]
        py = grid_pts[i, 1]
        ranges[i] = np.float32(math.sqrt(np.float64(px * px + py * py)))
    off = np.float32(20.0)
    blk = np.float32(27.0)
    min_u = max(_trunc_int((box[0] - off) / blk), 0)
    min_v = max(_trunc_int(box[1] / blk), 0)
    max_u = max(_trunc_int((box[2] - off) / blk), 0)
    max_v = max(_trunc_int(box[3] / blk), 0)
    beam_num = (max_u - min_u + 1) * (max_v - min_v + 1)
    avg = np.float32(-1.0)
    if beam_num > 1:
        avg = np.float32(0.0)
        # The C visits u in [min_u, max_u] (outer) and v in [min_v, max_v] (inner) and drops
        # a beam (beamNum--) when d <= 0.0001. A cell index v*8+u >= 64 reads past the 64
        # local ranges (UB, FORMAT §9): the model counts it as a dropped beam. Cells with
        # u > 63 or v > 7 are all such, so the loops stop there and they are counted at once.
        visited = max(max_u - min_u + 1, 0) * max(max_v - min_v + 1, 0)
        accepted = 0
        for u in range(min_u, min(max_u, 63) + 1):
            for v in range(min_v, min(max_v, 7) + 1):
                idx = v * 8 + u
                if idx >= 64:
                    continue
                d = ranges[idx]
                if not (d <= np.float32(0.0001)):
                    avg += d
                    accepted += 1
        beam_num -= visited - accepted
        if beam_num > 0:
            avg = avg / np.float32(beam_num)
        else:
            avg = np.float32(-1.0)
    return avg


@njit(**JIT)
def _average_range_rows(boxes, grids):
    out = np.empty(boxes.shape[0], dtype=np.float32)
    for i in range(boxes.shape[0]):
        out[i] = _average_range(boxes[i], grids[i])
    return out


def compute_average_range(boxes, grids) -> np.ndarray:
    """compute_average_range for rows of boxes (M, 4) (x1, y1, x2, y2) and grids (M, 64, 3)."""
    b = np.ascontiguousarray(boxes, F32).reshape(-1, 4)
    g = np.ascontiguousarray(np.broadcast_to(np.asarray(grids, F32), (b.shape[0], 64, 3)))
    return _average_range_rows(b, g)


@njit(inline="always", **JIT)
def _trace(grid, u0, v0, dx, dy, cls, bru, brv):
    # The C tests is_valid2D (bounds, then bit 0 of the cell) and then reads the same cell
    # again for the class bits; one read serves both. Inside the bounds u, v >= 0, so
    # roundf is floor(x + 0.5) (exact in binary64) and truncation does the floor.
    u = u0 + dx
    v = v0 + dy
    count = 0
    while u >= 0 and u <= bru and v >= 0 and v <= brv:  # also false for NaN
        val = grid[np.int64(np.float64(v) + 0.5), np.int64(np.float64(u) + 0.5)]
        if (val & 1) == 0:
            break
        count += 1
        if count > 180:
            return np.float32(-1.0)
        if val & cls:
            return np.float32(count)
        u += dx
        v += dy
    return np.float32(-1.0)


@njit(**JIT)
def _trace_rows(grid, u, v, dx, dy, cls, bru, brv):
    out = np.empty(u.size, dtype=np.float32)
    for i in range(u.size):
        out[i] = _trace(grid, u[i], v[i], dx[i], dy[i], np.uint16(cls[i]), bru, brv)
    return out


def trace_detection(k: MclConstants, u, v, dx, dy, cls_val) -> np.ndarray:
    """Ray march from cell (u, v) in steps (dx, dy): step count of the first cell with the
    class bit, or -1 on leaving free space or after TRACE_TH steps (vectorised over rays)."""
    arrs = [np.ascontiguousarray(a, F32).reshape(-1) for a in (u, v, dx, dy)]
    cls = np.ascontiguousarray(cls_val, np.int64).reshape(-1)
    return _trace_rows(k.grid, *arrs, cls, k.br_u, k.br_v)


@dataclass(frozen=True)
class PreparedDetections:
    """What fuse prepares once per detection row (C: labels, confidences, boxes, avg_ranges)."""

    n: int  # detNum after the C's (int) -> uint8 conversion, clamped to MAX_DETECT_NUM
    labels: np.ndarray  # int64 (n,)
    conf: np.ndarray  # float32 (n,)
    boxes: np.ndarray  # float32 (n, 4)
    avg_ranges: np.ndarray  # float32 (n,): compute_average_range / RESOLUTION
    use: np.ndarray  # uint8 (n,): label valid, localisation class, conf >= threshold
    cls_val: np.ndarray  # int64 (n,)
    dir_y: np.ndarray  # float32 (n,): y of uv2camera(box centre); x is 1


def prepare_detections(k: MclConstants, grid_pts, det61) -> PreparedDetections:
    """The per-row preparation of fuse(): det61 is the detection row without its timestamp."""
    det = np.asarray(det61, F32).reshape(-1)
    n_raw = det[0]
    n = int(n_raw) & 0xFF if np.isfinite(n_raw) else 0
    n = min(n, MAX_DETECT_NUM, (det.size - 1) // SEMANTIC_DATA_SIZE)
    slots = det[1 : 1 + SEMANTIC_DATA_SIZE * n].reshape(n, SEMANTIC_DATA_SIZE)
    with np.errstate(invalid="ignore"):
        labels = np.where(np.isfinite(slots[:, 0]), slots[:, 0], -1).astype(np.int64)
    conf = slots[:, 5].copy()
    boxes = np.ascontiguousarray(slots[:, 1:5])
    avg = compute_average_range(boxes, grid_pts) / k.resolution if n else np.zeros(0, F32)
    nclass = len(k.conf_th)
    # Labels outside 0..12 index loc_classes/conf_th out of bounds in the C (UB): skipped.
    in_range = (labels >= 0) & (labels < nclass)
    lab = np.where(in_range, labels, 0)
    use = in_range & (k.loc_classes[lab] != 0) & ~(conf < k.conf_th[lab])
    center = np.stack(
        [F32(0.5) * (boxes[:, 0] + boxes[:, 2]), F32(0.5) * (boxes[:, 1] + boxes[:, 3])], axis=1
    )
    direction = uv2camera(k, np.concatenate([center, np.zeros((n, 1), F32)], axis=1))
    return PreparedDetections(
        n=n,
        labels=lab,
        conf=conf,
        boxes=boxes,
        avg_ranges=np.ascontiguousarray(avg, F32),
        use=use.astype(np.uint8),
        cls_val=k.cls_val[lab].astype(np.int64),
        dir_y=np.ascontiguousarray(direction[:, 1]),
    )


@njit(**JIT)
def _semantic_exponent(P, c, s, use, labels, cls_val, dir_y, avg, grid, geo):
    ox, oy, res, maxy, bru, brv = geo
    n = P.shape[0]
    out = np.empty(n, dtype=np.float32)
    ny = grid.shape[0]
    nx = grid.shape[1]
    for i in range(n):
        dist = np.float32(0.0)
        mu, mv = _w2m(P[i, 0], P[i, 1], ox, oy, res, maxy)
        iu = np.int64(mu)
        iv = np.int64(mv)
        # A particle off the map would make the C read outside toy_map (UB): no class bits.
        sval = grid[iv, iu] if (0 <= iu < nx and 0 <= iv < ny) else np.uint16(0)
        for d in range(use.size):
            if use[d] == 0:
                continue
            cls = cls_val[d]
            if (sval & cls) != 0 and labels[d] != 1:
                continue
            x = (c[i] * np.float32(1.0) - s[i] * dir_y[d]) + P[i, 0]
            y = (s[i] * np.float32(1.0) + c[i] * dir_y[d]) + P[i, 1]
            tu, tv = _w2m(x, y, ox, oy, res, maxy)
            dx = tu - mu
            dy = tv - mv
            norm = np.float32(math.sqrt(np.float64(dx * dx + dy * dy)))
            if norm == 0:
                continue
            dx = dx / norm
            dy = dy / norm
            ray = _trace(grid, mu, mv, dx, dy, np.uint16(cls), bru, brv)
            if ray > np.float32(0.0):
                if avg[d] < np.float32(50.0) and avg[d] > 0.0:
                    t = (ray - avg[d]) / np.float32(10.0)
                    dist += t * t
            else:
                # C: dist += 9.1, a double add narrowed back to float
                dist = np.float32(np.float64(dist) + 9.1)
        out[i] = np.float32(-0.5) * dist
    return out


def compute_weights_semantic(
    k: MclConstants, particles, prepared: PreparedDetections, trig=None
) -> np.ndarray:
    """Semantic weight factor expf(-0.5*dist) per particle ((N, 4) -> (N,) float32)."""
    P = np.ascontiguousarray(particles, F32).reshape(-1, 4)
    c, s = _trig(P, trig)
    e = _semantic_exponent(
        P, c, s, prepared.use, prepared.labels, prepared.cls_val, prepared.dir_y,
        prepared.avg_ranges, k.grid, k.geo(),
    )  # fmt: skip
    return F32(1.0) * expf(e)


def fuse(k: MclConstants, particles: np.ndarray, grid_pts, det61, trig=None) -> int:
    """fuse(particles, grid, detections) in place: w *= semantic factor. Returns detNum."""
    prepared = prepare_detections(k, grid_pts, det61)
    if prepared.n:
        particles[:, 3] *= compute_weights_semantic(k, particles, prepared, trig)
    else:
        # detNum 0: the factor is expf(-0.5f*0) = 1 for every particle; w*1 is w
        pass
    return prepared.n


# ---------------------------------------------------------------------------------------
# resample and get_prediction


@njit(**JIT)
def _seq_sum(w):
    acc = np.float32(0.0)
    for i in range(w.size):
        acc += w[i]
    return acc


@njit(**JIT)
def _normalise_eff(cur):
    n = cur.shape[0]
    total = np.float32(0.0)
    for i in range(n):
        total += cur[i, 3]
    for i in range(n):
        cur[i, 3] = cur[i, 3] / total
    sq = np.float32(0.0)
    for i in range(n):
        sq += cur[i, 3] * cur[i, 3]
    return np.float32(1.0) / sq


@njit(**JIT)
def _systematic(cur, nxt, r, src):
    n = cur.shape[0]
    acc = cur[0, 3]
    i = 0
    frac = np.float32(1.0) / np.float32(n)
    for j in range(n):
        u = r + np.float32(j) * frac
        while u > acc and i < n - 1:
            i += 1
            acc += cur[i, 3]
        nxt[j, 0] = cur[i, 0]
        nxt[j, 1] = cur[i, 1]
        nxt[j, 2] = cur[i, 2]
        nxt[j, 3] = np.float32(1.0)
        src[j] = i


@njit(**JIT)
def _normalize_max(cur):
    m = np.float32(0.0)
    for i in range(cur.shape[0]):
        if cur[i, 3] > m:
            m = cur[i, 3]
    for i in range(cur.shape[0]):
        cur[i, 3] = cur[i, 3] / m


@njit(**JIT)
def _resample(cur, nxt, u, src):
    # u is the draw the C takes only when it resamples; the caller commits the RNG step
    # only if this returns 1.
    n = cur.shape[0]
    eff = _normalise_eff(cur)
    if eff < np.float32(100000000000.0) * np.float32(n):
        _systematic(cur, nxt, u / np.float32(n), src)
        return 1
    _normalize_max(cur)
    return 0


def resample(current: np.ndarray, nxt: np.ndarray, state: int) -> tuple[int, int, np.ndarray]:
    """resample(current, next): normalises current's weights in place; if it resamples, writes
    next (w = 1) with one RNG draw. Returns (swapped, state after, source index per slot;
    the identity when it did not resample)."""
    n = current.shape[0]
    u, drawn_state = lcg.draw(state)
    src = np.empty(n, dtype=np.int64)
    if _resample(current, nxt, F32(u), src):
        return 1, drawn_state, src
    return 0, state, np.arange(n, dtype=np.int64)


@njit(**JIT)
def _prediction_sums(P, s, c):
    sw = np.float32(0.0)
    for i in range(P.shape[0]):
        sw += P[i, 3]
    sx = np.float32(0.0)
    sy = np.float32(0.0)
    ss = np.float32(0.0)
    sc = np.float32(0.0)
    for i in range(P.shape[0]):
        w = P[i, 3]
        sx += P[i, 0] * w
        sy += P[i, 1] * w
        ss += s[i] * w
        sc += c[i] * w
    return sw, sx, sy, ss, sc


def sum_weights(particles) -> np.float32:
    """Sequential binary32 sum of the weights (the C's sum_weights)."""
    return F32(_seq_sum(np.ascontiguousarray(np.asarray(particles, F32)[:, 3])))


def get_prediction(particles: np.ndarray, trig=None) -> tuple[np.float32, np.float32, np.float32]:
    """Weighted mean pose (x, y) and atan2f of the weighted sin/cos sums, as the C."""
    P = np.ascontiguousarray(particles, F32)
    c, s = _trig(P, trig)
    # numba hands binary32 results back as Python floats (exactly); divide in binary32.
    sw, sx, sy, ss, sc = (F32(v) for v in _prediction_sums(P, s, c))
    with np.errstate(divide="ignore", invalid="ignore"):
        return sx / sw, sy / sw, F32(atan2f(ss, sc))
