"""The compiled step of N lane-keeping envs: the one implementation of the env step.

One numba kernel advances every env of a batch by one step in a single pass per env:
the angle and rate limits of the command, the exact ZOH step ``x <- [Phi Gamma] [x; delta;
rho_ref]`` (the state rows of :func:`lanekeep_env.discretize.step_matrix` without their
structural zeros, 41 of 63 entries, taken from a table of the distinct ``(v, mu,
bandwidth)`` matrices, not one copy per env: :func:`pack_step`), the outputs ``y = C x``
(D = 0: copies of states, ``dy_CG +- d dpsi``, three terms for ``ay_S``), the event walk
(curvature and mu steps, speed ramp), the reward (:mod:`lanekeep_env.reward`), the noisy
measurements of the signal table (:mod:`lanekeep_env.signals`, noise as in
:mod:`lanekeep_env.sensors`), the observation shift register (defined by
:class:`~lanekeep_env.observation.ObservationBuilder`), termination (lane departure of
the point ``d_lane`` ahead of the CG: ``|dy_CG + d_lane dpsi| > lane_margin``, from the
new state), truncation and, for the vector env, the autoreset. Episodes are drawn here
too (:func:`sample_into`). :class:`LaneKeepEnv` runs it with N = 1,
:class:`LaneKeepVectorEnv` with N envs (threads over envs for large N), so the two are
identical by construction. The plain-Python references the tests hold it against are in
``tests/reference_env.py``.

Random numbers. Each env owns a PCG64 stream (numpy's ``PCG64`` bit generator, the
generator of gymnasium's ``seeding.np_random``), advanced in the kernel: its 128-bit state
is held in :attr:`Batch.rng` and stepped with numpy's algorithm (XSL-RR output,
``next_double = (next_uint64 >> 11) 2^-53``), so the kernel draws exactly what numpy would.
An episode draws ``n_uniforms`` doubles, then its noise: 16-bit table indices, the
quarters of successive raw draws, lowest first, in blocks of
:func:`~lanekeep_env.sensors.block_rows` samples of the M measured signals. They are
drawn as needed instead of a whole block at reset; at the next reset (or at the end of a
block) the stream is jumped (PCG64 ``advance``) past the unused raws of the block. The
numbers are thus the same as drawing each block at once with numpy (``random`` and
``random_raw`` of the env's generator). The port of PCG64 is kept, rather than numpy
drawing the blocks and the kernel consuming them, because the blocks are drawn lazily
per env: drawing a whole 1024-row block per env at each reset would cost more than the
episodes use (about 80 rows with random actions); a block-drawing variant was not
measured.

Layout: the columns of the per-env rows and of the constants are named in declarative
tables (:data:`F_LAYOUT`, :data:`I_LAYOUT`, :data:`U_LAYOUT`, :data:`CF_FIELDS`,
:data:`CI_LAYOUT`); the column constants ``F_*``, ``I_*``, ``U_*``, ``C_*``, ``K_*`` are
looked up in them by name (numba reads them as compile-time constants). See
:class:`Batch` for the rows. The per-step outputs go to a fresh block whose rows are
:data:`INFO`, the reward (:data:`O_REW`) and the measurements (from :data:`O_MEAS`).

Speed (``benchmarks/env_throughput.py``): the step of an env is one pass over a packed
record of 48 doubles per distinct matrix (384 bytes instead of the 1080 of the full 15 x
9 stacked map, so that the table of a preset stays in the L2 cache), prefetched two envs
ahead; the single env's step is dominated by the call (numba checks and unboxes each
array argument).

Compilation: ``cache=True`` (numba caches next to this module); the first use on a
machine compiles the kernel (a few seconds, see ``benchmarks/env_throughput.py``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from llvmlite import binding as llvm_binding
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from . import signals
from .discretize import N_STATES, STEP_OUTPUTS, cache_key, output_matrix, step_matrix
from .plant import PLANT_STATES
from .reward import ACC_REF, DY_REF, JERK_REF, RATE_REF
from .road import A_REF_MAX, ROAD_TYPES
from .scenarios import Episode, Scenario
from .sensors import NOISE_TABLE, block_rows

__all__ = [
    "INFO",
    "MODE_NEXT_STEP",
    "MODE_NONE",
    "NEVER",
    "O_MEAS",
    "O_REW",
    "Batch",
    "seeded_generators",
]

#: Step of a padding event (never reached).
NEVER = 1 << 62
#: Autoreset modes of :meth:`Batch.step`.
MODE_NONE, MODE_NEXT_STEP = 0, 1


def _cols(layout: tuple[str, ...], *names: str) -> tuple[int, ...]:
    """Column numbers of ``names`` in ``layout`` (the kernel's column constants)."""
    return tuple(layout.index(n) for n in names)


# ---------------------------------------------------------------- per-env columns
#: Columns of a row of :attr:`Batch.f` (float64): the plant state (PLANT_STATES), the
#: applied and commanded steering angle [rad], the last ay_S [m/s^2], the current v [m/s],
#: mu and rho_ref [1/m], then the episode's v0, mu0, accel [m/s^2], bandwidth [Hz], dy0 [m].
F_LAYOUT = (*PLANT_STATES, "delta", "cmd", "ay", "v", "mu", "rho",
            "v0", "mu0", "accel", "bw", "dy0")  # fmt: skip
F_DELTA, F_CMD, F_AY, F_V, F_MU, F_RHO = _cols(F_LAYOUT, "delta", "cmd", "ay", "v", "mu", "rho")
F_V0, F_MU0, F_ACCEL, F_BW, F_DY0 = _cols(F_LAYOUT, "v0", "mu0", "accel", "bw", "dy0")
_DYCG = F_LAYOUT.index("dy_CG")
NF = len(F_LAYOUT)
#: Columns of a row of :attr:`Batch.i` (int64): step k, next curvature / mu event, step
#: of the next event, start / end step of the speed ramp, matrix index, road code, noise
#: quarter in the block, quarters buffered, pending matrix lookup, episode done.
I_LAYOUT = ("k", "ir", "imu", "next", "astart", "aend", "mat", "road",
            "q", "nleft", "pend", "done")  # fmt: skip
I_K, I_IR, I_IMU, I_NEXT, I_ASTART, I_AEND = _cols(
    I_LAYOUT, "k", "ir", "imu", "next", "astart", "aend")  # fmt: skip
I_MAT, I_ROAD, I_Q, I_NLEFT, I_PEND, I_DONE = _cols(
    I_LAYOUT, "mat", "road", "q", "nleft", "pend", "done")  # fmt: skip
NI = len(I_LAYOUT)
#: Columns of a row of :attr:`Batch.rng` (uint64): PCG64 state and increment (high, low
#: words), the raw draw whose 16-bit quarters are being used.
U_LAYOUT = ("state_hi", "state_lo", "inc_hi", "inc_lo", "buf")
U_SHI, U_SLO, U_IHI, U_ILO, U_BUF = _cols(U_LAYOUT, *U_LAYOUT)
NU = len(U_LAYOUT)
PEND_MATRIX, PEND_FIRST = 1, 2  # missing matrix for the next step / at reset

# ---------------------------------------------------------------- packed step record
#: Structurally nonzero columns of each state row of ``step_matrix`` (states, delta, rho):
#: beta and r do not see dpsi, dy_CG, rho; dpsi not dy_CG; the actuator only itself, delta.
PACK_COLS = ((0, 1, 4, 5, 6, 7), (0, 1, 4, 5, 6, 7), (0, 1, 2, 4, 5, 6, 7, 8),
             tuple(range(9)), (4, 5, 6, 7), (4, 5, 6, 7), (4, 5, 6, 7))  # fmt: skip
P_AY = sum(len(c) for c in PACK_COLS)  # 41: then the C row of ay_S at beta, r, delta_f
NP = 48  # record length (6 cache lines)

# ---------------------------------------------------------------- output block
#: Episode quantities of the info, after the STEP_OUTPUTS: applied and commanded
#: steering angle [rad], mu, rho_ref [1/m], v [m/s], t [s].
INFO_SCALARS = ("delta", "delta_cmd", "mu", "rho_ref", "v", "t")
#: Rows of the output block that are the info entries of a step (true values), by name.
INFO = (*STEP_OUTPUTS, *INFO_SCALARS)
#: Row of the reward; the measurements (:func:`lanekeep_env.signals.measured`, table
#: order) follow it: ``O_MEAS + M`` rows in all for ``M`` signals (:attr:`Batch.out_rows`).
O_REW = len(INFO)
O_MEAS = O_REW + 1
_O_INFO = dict(zip(INFO, range(len(INFO)), strict=True))
(O_DELTA, O_CMD, O_MU, O_RHO, O_V, O_T) = _cols(INFO, *INFO_SCALARS)
(O_DYS, O_DYT, O_DYCG, O_DPSI, O_R, O_BETA, O_AY, O_DELTAF) = _cols(INFO, *STEP_OUTPUTS)

# ---------------------------------------------------------------- constant tables
#: The scalar constants of a scenario, :attr:`Batch.cf` (float64) by name: how each is
#: computed. Variable-length parts follow (their offsets are entries of ``CI_LAYOUT``).
CF_FIELDS: tuple[tuple[str, Callable[[Scenario], float]], ...] = (
    ("dmax", lambda sc: sc.delta_max),
    ("rate", lambda sc: sc.delta_rate_max * sc.dt),  # [rad per step]
    ("dt", lambda sc: sc.dt),
    ("margin", lambda sc: sc.lane_margin),
    ("w_dy", lambda sc: sc.reward_w_dy),
    ("w_acc", lambda sc: sc.reward_w_acc),
    ("w_jerk", lambda sc: sc.reward_w_jerk),
    ("w_rate", lambda sc: sc.reward_w_rate),
    ("inv_dy", lambda sc: 1.0 / DY_REF),
    ("inv_acc", lambda sc: 1.0 / ACC_REF),
    ("inv_jerk", lambda sc: 1.0 / JERK_REF),
    ("inv_rate", lambda sc: 1.0 / RATE_REF),
    ("inv_dmax", lambda sc: 1.0 / sc.delta_max),
    ("v_lo", lambda sc: sc.v_range[0]),
    ("v_hi", lambda sc: sc.v_range[1]),
    ("v_grid", lambda sc: sc.v_grid),
    ("mu_lo", lambda sc: sc.mu_range[0]),
    ("mu_hi", lambda sc: sc.mu_range[1]),
    ("mu_grid", lambda sc: sc.mu_grid),
    ("bw_lo", lambda sc: sc.bandwidth_hz_range[0]),
    ("bw_hi", lambda sc: sc.bandwidth_hz_range[1]),
    ("bw_grid", lambda sc: sc.bandwidth_grid_hz),
    ("accel_prob", lambda sc: sc.accel_prob),
    ("accel_lo", lambda sc: sc.accel_range[0]),
    ("accel_hi", lambda sc: sc.accel_range[1]),
    ("event_lo", lambda sc: sc.event_time_range[0]),
    ("event_hi", lambda sc: sc.event_time_range[1]),
    ("dy0_max", lambda sc: sc.dy0_max),
    ("curve_scale", lambda sc: sc.curve_scale),
    ("a_ref", lambda sc: A_REF_MAX),
    ("vb_lo", lambda sc: max(sc.v_bounds[0], sc.v_ramp_grid)),
    ("vb_hi", lambda sc: sc.v_bounds[1]),
    ("v_ramp_grid", lambda sc: sc.v_ramp_grid),
    ("d_lane", lambda sc: sc.d_lane),
    ("d_s", lambda sc: sc.d_s),
    ("d_t", lambda sc: sc.d_t),
)
CF_LAYOUT = tuple(name for name, _ in CF_FIELDS)
C_DMAX, C_RATE, C_DT, C_MARGIN = _cols(CF_LAYOUT, "dmax", "rate", "dt", "margin")
C_WDY, C_WACC, C_WJERK, C_WRATE = _cols(CF_LAYOUT, "w_dy", "w_acc", "w_jerk", "w_rate")
C_IDY, C_IACC, C_IJERK, C_IRATE, C_DINV = _cols(
    CF_LAYOUT, "inv_dy", "inv_acc", "inv_jerk", "inv_rate", "inv_dmax")  # fmt: skip
C_VLO, C_VHI, C_VGRID, C_MULO, C_MUHI, C_MUGRID, C_BWLO, C_BWHI, C_BWGRID = _cols(
    CF_LAYOUT, "v_lo", "v_hi", "v_grid", "mu_lo", "mu_hi", "mu_grid", "bw_lo", "bw_hi",
    "bw_grid")  # fmt: skip
C_APROB, C_ALO, C_AHI, C_EVLO, C_EVHI, C_DY0MAX, C_CSCALE, C_AREF = _cols(
    CF_LAYOUT, "accel_prob", "accel_lo", "accel_hi", "event_lo", "event_hi", "dy0_max",
    "curve_scale", "a_ref")  # fmt: skip
C_VBLO, C_VBHI, C_VRGRID, C_DLANE, C_DS, C_DTAIL = _cols(
    CF_LAYOUT, "vb_lo", "vb_hi", "v_ramp_grid", "d_lane", "d_s", "d_t")  # fmt: skip
#: The integer constants of a scenario, :attr:`Batch.ci` (int64) by name: episode steps,
#: noise quarters and raw draws per block, uniforms per episode, event counts, speed-ramp
#: steps, the observation's sizes (S signals, H, H_u, measurement part, dim), the event
#: table widths, the grid sizes and table offsets of v, mu and bandwidth, the measured
#: signals M, then the offsets of the variable parts: noise stds (M, in ``cf``), noise
#: table (``cf``), observation offsets and inverse scales (S, ``cf``), road codes
#: (``ci``), info rows of the measured sources (M, ``ci``), measured index of each
#: observed signal (S, ``ci``).
CI_LAYOUT = (
    "steps", "nqb", "nraw", "nunif", "max_curve", "mu_lo", "mu_hi", "curve_lo", "curve_hi",
    "accel_steps", "mu_with_curve", "nroads", "S", "H", "Hu", "dim", "ny", "wr", "wm",
    "v_n", "v_tab", "mu_n", "mu_tab", "bw_n", "bw_tab", "M",
    "at_std", "at_noise", "at_obs_off", "at_obs_inv", "at_roads", "at_src", "at_obs_sig",
)  # fmt: skip
K_STEPS, K_NQB, K_NRAW, K_NUNIF, K_MCURVE, K_MULO, K_MUHI, K_CSLO, K_CSHI = _cols(
    CI_LAYOUT, "steps", "nqb", "nraw", "nunif", "max_curve", "mu_lo", "mu_hi", "curve_lo",
    "curve_hi")  # fmt: skip
K_ADUR, K_WCURVE, K_NROADS, K_S, K_H, K_HU, K_DIM, K_NY, K_WR, K_WM = _cols(
    CI_LAYOUT, "accel_steps", "mu_with_curve", "nroads", "S", "H", "Hu", "dim", "ny", "wr",
    "wm")  # fmt: skip
K_VN, K_VTAB, K_MUN, K_MUTAB, K_BWN, K_BWTAB, K_M = _cols(
    CI_LAYOUT, "v_n", "v_tab", "mu_n", "mu_tab", "bw_n", "bw_tab", "M")  # fmt: skip
K_STD, K_NOISE, K_OBSOFF, K_OBSINV, K_ROADS, K_SRC, K_OBSSIG = _cols(
    CI_LAYOUT, "at_std", "at_noise", "at_obs_off", "at_obs_inv", "at_roads", "at_src",
    "at_obs_sig")  # fmt: skip
_ROAD_STRAIGHT, _ROAD_STEPS, _ROAD_REVERSAL = _cols(ROAD_TYPES, "straight", "steps", "reversal")
_TAB_MAX = 1 << 20  # largest precomputed grid table of a drawn value

# ---------------------------------------------------------------- cache prefetch
#: Envs ahead whose step record :func:`step_range` prefetches: the records are read in the
#: envs' random order of matrices (+5 % steps/s at N = 4096, nominal scenario, 2046 records;
#: median of ten alternating in-process measurements against the kernel without it).
_PREFETCH_AHEAD = 2
#: LLVM's name of the intrinsic: opaque pointers from LLVM 15 on.
_PREFETCH_NAME = "llvm.prefetch." + ("p0" if llvm_binding.llvm_version_info >= (15,) else "p0i8")


@intrinsic
def _prefetch(typingctx, arr, idx):
    """Hint the CPU to load the cache line of the flat element ``idx`` of the C-contiguous
    array ``arr`` (LLVM's ``prefetch``: read, keep in all cache levels); no effect on values."""
    sig = types.void(arr, idx)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.bitcast(builder.gep(ary.data, [args[1]]), ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [ptr.type, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, _PREFETCH_NAME)
        builder.call(fn, [ptr, i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return sig, codegen


# ---------------------------------------------------------------- PCG64 (numpy's)
_M32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_S16 = np.uint64(16)
_S11 = np.uint64(11)
_S58 = np.uint64(58)
_S63 = np.uint64(63)
_S64 = np.uint64(64)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)
_M16 = np.uint64(0xFFFF)
_MULT_HI = np.uint64(2549297995355413924)
_MULT_LO = np.uint64(4865540595714422341)
_TWO_M53 = 1.0 / 9007199254740992.0


@njit(cache=True, inline="always")
def _mul64(a, b):
    """Full 128-bit product of two uint64 as (high, low)."""
    a0, a1 = a & _M32, a >> _S32
    b0, b1 = b & _M32, b >> _S32
    p0, p1, p2, p3 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p0 >> _S32) + (p1 & _M32) + (p2 & _M32)
    return p3 + (p1 >> _S32) + (p2 >> _S32) + (mid >> _S32), (p0 & _M32) | (mid << _S32)


@njit(cache=True, inline="always")
def _mul128(ah, al, bh, bl):
    """(a * b) mod 2^128 of 128-bit values given as (high, low)."""
    h, lo = _mul64(al, bl)
    return h + al * bh + ah * bl, lo


@njit(cache=True, inline="always")
def _add128(ah, al, bh, bl):
    lo = al + bl
    return ah + bh + (_ONE if lo < al else _ZERO), lo


@njit(cache=True, inline="always")
def _pcg_next(sh, sl, ih, il):
    """numpy's ``PCG64.next_uint64`` on scalars: the new state (high, low) and the output
    (LCG step, then the XSL-RR output of the new state)."""
    h, lo = _mul128(sh, sl, _MULT_HI, _MULT_LO)
    h, lo = _add128(h, lo, ih, il)
    x = h ^ lo
    rot = h >> _S58
    return h, lo, (x >> rot) | (x << ((_S64 - rot) & _S63))


@njit(cache=True, inline="always")
def _draw16(q, nl, buf, sh, sl, ih, il, nqb):
    """Next 16-bit noise table index of a stream, on scalars: the quarters of successive
    raw draws, lowest first, in blocks of ``nqb`` quarters (``q`` the quarter in the block,
    ``nl`` the quarters left in ``buf``). Returns (index, q, nl, buf, state high, low)."""
    if q == nqb:  # block used up: the next starts at a fresh raw draw
        q = 0
        nl = 0
    if nl == 0:
        sh, sl, buf = _pcg_next(sh, sl, ih, il)
        nl = 4
    return np.int64(buf & _M16), q + 1, nl - 1, buf >> _S16, sh, sl


@njit(cache=True, inline="always")
def _next64(U, i):
    """:func:`_pcg_next` of env ``i``'s stream."""
    h, lo, out = _pcg_next(U[i, U_SHI], U[i, U_SLO], U[i, U_IHI], U[i, U_ILO])
    U[i, U_SHI], U[i, U_SLO] = h, lo
    return out


@njit(cache=True)
def _uniform(U, i):
    return np.float64(_next64(U, i) >> _S11) * _TWO_M53


@njit(cache=True)
def _jump(U, i, delta):
    """``PCG64.advance(delta)``: the state after ``delta`` draws (O(log delta))."""
    am_h, am_l, ap_h, ap_l = _ZERO, _ONE, _ZERO, _ZERO
    cm_h, cm_l, cp_h, cp_l = _MULT_HI, _MULT_LO, U[i, U_IHI], U[i, U_ILO]
    d = delta
    while d > 0:
        if d & 1:
            am_h, am_l = _mul128(am_h, am_l, cm_h, cm_l)
            th, tl = _mul128(ap_h, ap_l, cm_h, cm_l)
            ap_h, ap_l = _add128(th, tl, cp_h, cp_l)
        th, tl = _add128(cm_h, cm_l, _ZERO, _ONE)
        cp_h, cp_l = _mul128(th, tl, cp_h, cp_l)
        cm_h, cm_l = _mul128(cm_h, cm_l, cm_h, cm_l)
        d >>= 1
    h, lo = _mul128(am_h, am_l, U[i, U_SHI], U[i, U_SLO])
    U[i, U_SHI], U[i, U_SLO] = _add128(h, lo, ap_h, ap_l)


# ---------------------------------------------------------------- matrix table (hash)
@njit(cache=True, inline="always")
def _hash(v, mu, bw, mask):
    h = np.int64(v * 1e6) * 73856093 ^ np.int64(mu * 1e6) * 19349663
    return (h ^ np.int64(bw * 1e6) * 83492791) & mask


@njit(cache=True)
def _find(H, v, mu, bw):
    """Table index of the key ``(v, mu, bw)``, -1 if absent (open addressing on the rows
    ``(v, mu, bw, index)`` of ``H``, NaN v: an empty slot)."""
    mask = H.shape[0] - 1
    h = _hash(v, mu, bw, mask)
    while True:
        kv = H[h, 0]
        if kv != kv:  # NaN: empty slot
            return -1
        if kv == v and H[h, 1] == mu and H[h, 2] == bw:
            return np.int64(H[h, 3])
        h = (h + 1) & mask


@njit(cache=True)
def _insert(H, v, mu, bw, idx):
    mask = H.shape[0] - 1
    h = _hash(v, mu, bw, mask)
    while H[h, 0] == H[h, 0]:
        h = (h + 1) & mask
    H[h, 0], H[h, 1], H[h, 2], H[h, 3] = v, mu, bw, idx


@njit(cache=True)
def _lookup(i, F, I, H):
    """Set env ``i``'s matrix index for its current (v, mu, bw); False if not tabled."""
    m = _find(H, F[i, F_V], F[i, F_MU], F[i, F_BW])
    if m < 0:
        return False
    I[i, I_MAT] = m
    return True


# ---------------------------------------------------------------- episodes
@njit(cache=True, inline="always")
def _draw_value(CF, lo, hi, grid, n, tab, u):
    """A drawn value: uniform on ``[lo, hi]``, quantized to ``grid`` (``m`` in 0..n)."""
    if hi == lo:
        return lo
    if grid <= 0.0:
        return lo + u * (hi - lo)
    m = min(math.floor(u * (n + 1)), n)
    if tab >= 0:  # the values round(lo + m grid, 10), computed by Python
        return CF[tab + m]
    return np.rint((lo + m * grid) * 1e10) / 1e10


@njit(cache=True, inline="always")
def _step_of(t, dt, last):
    return min(max(np.int64(np.rint(t / dt)), 1), last)


@njit(cache=True)
def sample_into(i, F, I, U, CF, CI):
    """Draw env ``i``'s next episode into its rows from ``n_uniforms`` uniforms of its
    stream: speed, adhesion, bandwidth, road, curvature and mu events, speed ramp, offset.

    First jumps the stream past the unused rest of the current noise block.
    """
    used = (I[i, I_Q] + 3) // 4
    if CI[K_NRAW] > used:
        _jump(U, i, CI[K_NRAW] - used)
    I[i, I_Q] = 0
    I[i, I_NLEFT] = 0
    nu = CI[K_NUNIF]
    u = np.empty(nu)
    for j in range(nu):
        u[j] = _uniform(U, i)
    dt, ev_lo, ev_hi, last = CF[C_DT], CF[C_EVLO], CF[C_EVHI], CI[K_STEPS]
    v0 = _draw_value(CF, CF[C_VLO], CF[C_VHI], CF[C_VGRID], CI[K_VN], CI[K_VTAB], u[0])
    mu0 = _draw_value(CF, CF[C_MULO], CF[C_MUHI], CF[C_MUGRID], CI[K_MUN], CI[K_MUTAB], u[1])
    bw = _draw_value(CF, CF[C_BWLO], CF[C_BWHI], CF[C_BWGRID], CI[K_BWN], CI[K_BWTAB], u[2])
    nroads = CI[K_NROADS]
    road = CI[CI[K_ROADS] + min(np.int64(u[3] * nroads), nroads - 1)]
    n_lo, n_hi = CI[K_CSLO], CI[K_CSHI]
    if road == _ROAD_STRAIGHT:
        nc = 0
    elif road == _ROAD_REVERSAL:
        nc = 2
    else:
        nc = n_lo + min(np.int64(u[4] * (n_hi - n_lo + 1)), n_hi - n_lo)
    dy0 = CF[C_DY0MAX] * (2.0 * u[5] - 1.0)
    accel, a_start, a_end = 0.0, last, last
    if u[6] < CF[C_APROB]:
        a_lo, a_hi = CF[C_ALO], CF[C_AHI]
        accel = (a_lo + u[7] * (a_hi - a_lo)) * (1.0 if u[8] < 0.5 else -1.0)
        a_start = _step_of(ev_lo + u[9] * (ev_hi - ev_lo), dt, last)
        a_end = a_start + CI[K_ADUR]
    m = CI[K_MCURVE]
    wr, wm = CI[K_WR], CI[K_WM]
    times = np.empty(max(nc, 1))
    for j in range(nc):  # sorted event times (insertion sort)
        t = ev_lo + u[10 + j] * (ev_hi - ev_lo)
        p = j
        while p > 0 and times[p - 1] > t:
            times[p] = times[p - 1]
            p -= 1
        times[p] = t
    rho = CF[C_CSCALE] * CF[C_AREF] / (v0 * v0)
    for j in range(wr):
        I[i, NI + j] = NEVER
        F[i, NF + j] = 0.0
    if road == _ROAD_STEPS:
        for j in range(nc):
            s = 1.0 if u[10 + m + j] < 0.5 else -1.0
            I[i, NI + j] = _step_of(times[j], dt, last)
            F[i, NF + j] = s * rho if j % 2 == 0 else 0.0
    elif road == _ROAD_REVERSAL:
        s = 1.0 if u[10 + m] < 0.5 else -1.0
        I[i, NI + 0] = _step_of(times[0], dt, last)
        F[i, NF + 0] = s * rho
        I[i, NI + 1] = _step_of(times[1], dt, last)
        F[i, NF + 1] = -s * rho
    base = 10 + 2 * m
    mu_lo, mu_hi = CI[K_MULO], CI[K_MUHI]
    n_mu = mu_lo + min(np.int64(u[base] * (mu_hi - mu_lo + 1)), mu_hi - mu_lo)
    for j in range(wm):
        I[i, NI + wr + j] = NEVER
        F[i, NF + wr + j] = 0.0
    n_ev = 0
    for j in range(n_mu + 1):
        if j < n_mu:
            tk = _step_of(ev_lo + u[base + 1 + j] * (ev_hi - ev_lo), dt, last)
            uv = u[base + 1 + mu_hi + j]
        elif CI[K_WCURVE] != 0 and nc > 0:  # one more step with the last curvature step
            tk = I[i, NI + nc - 1]
            uv = u[nu - 1]
        else:
            break
        val = _draw_value(CF, CF[C_MULO], CF[C_MUHI], CF[C_MUGRID], CI[K_MUN], CI[K_MUTAB], uv)
        p = n_ev  # insertion, sorted by (step, value) as Python's sorted() of pairs
        while p > 0 and (
            I[i, NI + wr + p - 1] > tk
            or (I[i, NI + wr + p - 1] == tk and F[i, NF + wr + p - 1] > val)
        ):
            I[i, NI + wr + p] = I[i, NI + wr + p - 1]
            F[i, NF + wr + p] = F[i, NF + wr + p - 1]
            p -= 1
        I[i, NI + wr + p] = tk
        F[i, NF + wr + p] = val
        n_ev += 1
    F[i, F_V0], F[i, F_MU0], F[i, F_BW], F[i, F_ACCEL], F[i, F_DY0] = v0, mu0, bw, accel, dy0
    I[i, I_ASTART], I[i, I_AEND], I[i, I_ROAD] = a_start, a_end, road


@njit(cache=True)
def _advance(i, k, F, I, CF, CI):
    """Apply the events of step ``k`` to env ``i`` (curvature and mu steps due, the speed
    on the ramp); True if its plant matrix changes (mu or v)."""
    changed = False
    if k >= I[i, I_NEXT]:
        wr = CI[K_WR]
        ir = I[i, I_IR]
        while I[i, NI + ir] <= k:
            F[i, F_RHO] = F[i, NF + ir]
            ir += 1
        imu = I[i, I_IMU]
        while I[i, NI + wr + imu] <= k:
            F[i, F_MU] = F[i, NF + wr + imu]
            imu += 1
            changed = True
        I[i, I_IR], I[i, I_IMU] = ir, imu
        I[i, I_NEXT] = min(I[i, NI + ir], I[i, NI + wr + imu])
    accel = F[i, F_ACCEL]
    if accel != 0.0 and I[i, I_ASTART] <= k <= I[i, I_AEND]:
        t = (min(k, I[i, I_AEND]) - I[i, I_ASTART]) * CF[C_DT]  # scenarios.ramp_speed
        g = CF[C_VRGRID]
        v = min(max(F[i, F_V0] + accel * t, CF[C_VBLO]), CF[C_VBHI])
        v = np.rint(np.rint(v / g) * g * 1e10) / 1e10
        if v != F[i, F_V]:
            F[i, F_V] = v
            changed = True
    return changed


@njit(cache=True)
def begin(i, F, I, H, CF, CI):
    """State at step 0 of the drawn episode (events of step 0); False if its matrix is new."""
    for j in range(N_STATES):
        F[i, j] = 0.0
    F[i, _DYCG] = F[i, F_DY0]
    F[i, F_DELTA] = F[i, F_CMD] = F[i, F_AY] = F[i, F_RHO] = 0.0
    F[i, F_V], F[i, F_MU] = F[i, F_V0], F[i, F_MU0]
    wr = CI[K_WR]
    I[i, I_K] = I[i, I_IR] = I[i, I_IMU] = I[i, I_DONE] = 0
    I[i, I_NEXT] = min(I[i, NI + 0], I[i, NI + wr])
    _advance(i, 0, F, I, CF, CI)
    if _lookup(i, F, I, H):
        I[i, I_PEND] = 0
        return True
    I[i, I_PEND] = PEND_FIRST
    return False


# ---------------------------------------------------------------- measurement, observation
@njit(cache=True, inline="always")
def _measure(i, I, U, CF, CI, OUT):
    """The noisy measurements of env ``i`` into ``OUT[O_MEAS:O_MEAS + M, i]``: for each
    signal of the table its source row of ``OUT`` plus one noise table entry times its
    standard deviation (one 16-bit draw per signal, table order)."""
    nqb, nz, std, src = CI[K_NQB], CI[K_NOISE], CI[K_STD], CI[K_SRC]
    q, nl, buf, sh, sl = I[i, I_Q], I[i, I_NLEFT], U[i, U_BUF], U[i, U_SHI], U[i, U_SLO]
    ih, il = U[i, U_IHI], U[i, U_ILO]
    for j in range(CI[K_M]):
        n, q, nl, buf, sh, sl = _draw16(q, nl, buf, sh, sl, ih, il, nqb)
        OUT[O_MEAS + j, i] = OUT[CI[src + j], i] + CF[nz + n] * CF[std + j]
    I[i, I_Q], I[i, I_NLEFT] = q, nl
    U[i, U_SHI], U[i, U_SLO], U[i, U_BUF] = sh, sl, buf


@njit(cache=True, inline="always")
def _observe_now(i, OBS, OUT, CF, CI):
    """Lag 0 of env ``i``'s observation: the observed measurements, normalized."""
    off, inv, sig = CI[K_OBSOFF], CI[K_OBSINV], CI[K_OBSSIG]
    for j in range(CI[K_S]):
        y = OUT[O_MEAS + CI[sig + j], i]
        OBS[i, j] = np.float32((y - CF[off + j]) * CF[inv + j])


@njit(cache=True, inline="always")
def _observe_reset(i, BUF, OBS, OUT, CF, CI):
    """First observation of env ``i`` into ``OBS[i]`` and its register ``BUF[i]``: every
    lag the first normalized measurement, the commands 0."""
    S, ny, dim = CI[K_S], CI[K_NY], CI[K_DIM]
    _observe_now(i, OBS, OUT, CF, CI)
    for j in range(S, ny):
        OBS[i, j] = OBS[i, j - S]
    for j in range(ny, dim):
        OBS[i, j] = 0.0
    for j in range(dim):
        BUF[i, j] = OBS[i, j]


@njit(cache=True, inline="always")
def _outputs(i, P, m, x0, x1, x2, x3, x4, CF, OUT):
    """``y = C x`` of the STEP_OUTPUTS (D = 0) into their rows of ``OUT``: copies of
    states, the displacements ``dy_CG +- d dpsi`` and ``ay_S`` from its three-term C row
    (:func:`pack_step` checks this map against ``output_matrix``)."""
    OUT[O_DYS, i] = x3 + CF[C_DS] * x2
    OUT[O_DYT, i] = x3 - CF[C_DTAIL] * x2
    OUT[O_DYCG, i], OUT[O_DPSI, i], OUT[O_R, i], OUT[O_BETA, i] = x3, x2, x1, x0
    OUT[O_AY, i] = P[m, P_AY] * x0 + P[m, P_AY + 1] * x1 + P[m, P_AY + 2] * x4
    OUT[O_DELTAF, i] = x4


@njit(cache=True)
def first(i, F, I, U, P, CF, CI, BUF, OBS, OUT, DONE):
    """Outputs at reset (``C x0``), first measurement and observation of env ``i``."""
    _outputs(i, P, I[i, I_MAT], F[i, 0], F[i, 1], F[i, 2], F[i, 3], F[i, 4], CF, OUT)
    OUT[O_DELTA, i] = OUT[O_CMD, i] = OUT[O_T, i] = 0.0
    OUT[O_MU, i], OUT[O_RHO, i], OUT[O_V, i] = F[i, F_MU], F[i, F_RHO], F[i, F_V]
    OUT[O_REW, i] = 0.0
    DONE[0, i] = DONE[1, i] = False
    _measure(i, I, U, CF, CI, OUT)
    _observe_reset(i, BUF, OBS, OUT, CF, CI)
    I[i, I_PEND] = 0


@njit(cache=True)
def _reset_env(i, F, I, U, P, CF, CI, H, BUF, OBS, OUT, DONE):
    """Autoreset of env ``i`` (a new episode and its first outputs); 1 if its matrix is new."""
    sample_into(i, F, I, U, CF, CI)
    if not begin(i, F, I, H, CF, CI):
        return 1
    first(i, F, I, U, P, CF, CI, BUF, OBS, OUT, DONE)
    return 0


@njit(cache=True, nogil=True)
def step_range(lo, hi, A, mode, F, I, U, P, CF, CI, H, BUF, OBS, OUT, DONE):
    """Advance the envs ``lo <= i < hi`` one step; returns the number of matrix misses.

    The helpers on the path of a step (:func:`_outputs`, :func:`_measure`,
    :func:`_observe_now`) are inlined (numba ``inline="always"``): a numba call that takes
    arrays costs two atomic reference counts per array; resets and event changes call out.
    Releases the GIL, so that disjoint ranges may run in parallel threads.
    """
    rate, dmax, dt = CF[C_RATE], CF[C_DMAX], CF[C_DT]
    dlane, margin = CF[C_DLANE], CF[C_MARGIN]
    wdy, wacc, wjerk, wrate = CF[C_WDY], CF[C_WACC], CF[C_WJERK], CF[C_WRATE]
    idy, iacc, ijerk, irate = CF[C_IDY], CF[C_IACC], CF[C_IJERK], CF[C_IRATE]
    steps, dim = CI[K_STEPS], CI[K_DIM]
    S, ny, dinv = CI[K_S], CI[K_NY], CF[C_DINV]
    nmiss = 0
    for i in range(lo, hi):
        if i + _PREFETCH_AHEAD < hi:  # the step record of a later env, into the cache
            m_next = I[i + _PREFETCH_AHEAD, I_MAT] * NP
            for line in range(0, NP, 8):
                _prefetch(P, m_next + line)
        if mode == MODE_NEXT_STEP and I[i, I_DONE] != 0:  # autoreset: action ignored
            nmiss += _reset_env(i, F, I, U, P, CF, CI, H, BUF, OBS, OUT, DONE)
            continue
        # limits of the command
        a = A[i]
        a = 1.0 if a > 1.0 else (-1.0 if a < -1.0 else a)
        cmd = a * dmax
        prev = F[i, F_DELTA]
        d = cmd - prev
        delta = cmd if -rate <= d <= rate else prev + math.copysign(rate, d)
        # the state rows of step_matrix, structural zeros skipped (pack_step), same order
        m = I[i, I_MAT]
        rho0 = F[i, F_RHO]
        b0, b1, b2, b3 = F[i, 0], F[i, 1], F[i, 2], F[i, 3]
        b4, b5, b6 = F[i, 4], F[i, 5], F[i, 6]
        x0 = P[m, 0] * b0 + P[m, 1] * b1 + P[m, 2] * b4 + P[m, 3] * b5 + P[m, 4] * b6
        x0 = x0 + P[m, 5] * delta
        x1 = P[m, 6] * b0 + P[m, 7] * b1 + P[m, 8] * b4 + P[m, 9] * b5 + P[m, 10] * b6
        x1 = x1 + P[m, 11] * delta
        x2 = P[m, 12] * b0 + P[m, 13] * b1 + P[m, 14] * b2 + P[m, 15] * b4 + P[m, 16] * b5
        x2 = x2 + P[m, 17] * b6 + P[m, 18] * delta + P[m, 19] * rho0
        x3 = P[m, 20] * b0 + P[m, 21] * b1 + P[m, 22] * b2 + P[m, 23] * b3 + P[m, 24] * b4
        x3 = x3 + P[m, 25] * b5 + P[m, 26] * b6 + P[m, 27] * delta + P[m, 28] * rho0
        x4 = P[m, 29] * b4 + P[m, 30] * b5 + P[m, 31] * b6 + P[m, 32] * delta
        x5 = P[m, 33] * b4 + P[m, 34] * b5 + P[m, 35] * b6 + P[m, 36] * delta
        x6 = P[m, 37] * b4 + P[m, 38] * b5 + P[m, 39] * b6 + P[m, 40] * delta
        F[i, 0], F[i, 1], F[i, 2], F[i, 3] = x0, x1, x2, x3
        F[i, 4], F[i, 5], F[i, 6] = x4, x5, x6
        _outputs(i, P, m, x0, x1, x2, x3, x4, CF, OUT)
        dy_s, ay_s = OUT[O_DYS, i], OUT[O_AY, i]
        # events of the next hold interval (a call only when one is due or v ramps)
        k = I[i, I_K] + 1
        I[i, I_K] = k
        miss = 0
        if k >= I[i, I_NEXT] or F[i, F_ACCEL] != 0.0:
            if _advance(i, k, F, I, CF, CI):
                if not _lookup(i, F, I, H):
                    I[i, I_PEND] = PEND_MATRIX
                    miss = 1
        v, rho = F[i, F_V], F[i, F_RHO]
        # reward (module docstring of lanekeep_env.reward)
        ra = dy_s * idy
        rb = (ay_s - v * v * rho) * iacc
        rc = ((ay_s - F[i, F_AY]) / dt) * ijerk
        rd = ((delta - prev) / dt) * irate
        cost = wdy * ra * ra + wacc * rb * rb + wjerk * rc * rc
        cost = cost + wrate * rd * rd
        OUT[O_REW, i] = 1.0 / (1.0 + cost)
        F[i, F_AY], F[i, F_CMD], F[i, F_DELTA] = ay_s, cmd, delta
        OUT[O_DELTA, i], OUT[O_CMD, i], OUT[O_MU, i], OUT[O_RHO, i] = delta, cmd, F[i, F_MU], rho
        OUT[O_V, i], OUT[O_T, i] = v, k * dt
        _measure(i, I, U, CF, CI, OUT)
        # observation: the new measurements, then the previous ones one lag older, the
        # command normalized, the older commands (the shift register of ObservationBuilder)
        _observe_now(i, OBS, OUT, CF, CI)
        for j in range(S, ny):
            OBS[i, j] = BUF[i, j - S]
        if dim > ny:
            OBS[i, ny] = np.float32(cmd * dinv)
            for j in range(ny + 1, dim):
                OBS[i, j] = BUF[i, j - 1]
        for j in range(dim):
            BUF[i, j] = OBS[i, j]
        # end of the episode: lane departure at d_lane ahead of the CG, or time
        term = abs(x3 + dlane * x2) > margin
        trunc = k >= steps
        DONE[0, i], DONE[1, i] = term, trunc
        done = term or trunc
        I[i, I_DONE] = 1 if done else 0
        nmiss += miss
    return nmiss


@njit(cache=True)
def _sample_rows(idx, F, I, U, CF, CI):
    for i in idx:
        sample_into(i, F, I, U, CF, CI)


@njit(cache=True)
def _begin_rows(idx, F, I, H, CF, CI):
    nmiss = 0
    for i in idx:
        if not begin(i, F, I, H, CF, CI):
            nmiss += 1
    return nmiss


@njit(cache=True)
def _first_rows(idx, F, I, U, P, CF, CI, BUF, OBS, OUT, DONE):
    for i in idx:
        first(i, F, I, U, P, CF, CI, BUF, OBS, OUT, DONE)


# ---------------------------------------------------------------- Python side
def _grid_table(lo: float, hi: float, grid: float) -> tuple[int, list[float] | None]:
    """``n`` of a grid ``[lo, hi]`` and its values ``round(lo + m grid, 10)`` (or None)."""
    if hi == lo or grid <= 0.0:
        return 0, None
    n = math.floor((hi - lo) / grid + 1e-9)
    if n + 1 > _TAB_MAX:
        return n, None
    return n, [round(lo + m * grid, 10) for m in range(n + 1)]


def _constants(sc: Scenario) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """The kernel's constant float and int arrays of a scenario (:data:`CF_FIELDS`,
    :data:`CI_LAYOUT`) and the measured signals (the table's, at this call)."""
    table = signals.table()
    names = tuple(s.name for s in table)
    bad = [(s.name, s.source) for s in table if s.source not in _O_INFO]
    if bad:
        raise ValueError(f"signals: source not an info entry {bad}; allowed: {INFO}")
    obs = [signals.signal(n) for n in sc.observe]
    M, S, H, Hu = len(table), len(obs), sc.history, sc.command_history
    cf = [fn(sc) for _, fn in CF_FIELDS]
    ci = dict.fromkeys(CI_LAYOUT, 0)
    ci["at_std"] = len(cf)
    cf += signals.noise_std(sc, names)
    ci["at_obs_off"] = len(cf)
    cf += [s.offset for s in obs]
    ci["at_obs_inv"] = len(cf)
    cf += [1.0 / s.scale for s in obs]
    for name, (lo, hi, g) in (
        ("v", (*sc.v_range, sc.v_grid)),
        ("mu", (*sc.mu_range, sc.mu_grid)),
        ("bw", (*sc.bandwidth_hz_range, sc.bandwidth_grid_hz)),
    ):
        n, tab = _grid_table(lo, hi, g)
        ci[f"{name}_n"] = n
        ci[f"{name}_tab"] = -1 if tab is None else len(cf)
        cf += tab or []
    ci["at_noise"] = len(cf)
    rows = block_rows(sc)
    ci.update(
        steps=sc.episode_steps, nqb=rows * M, nraw=(rows * M + 3) // 4, nunif=sc.n_uniforms,
        max_curve=sc.max_curve_events, mu_lo=sc.mu_steps[0], mu_hi=sc.mu_steps[1],
        curve_lo=sc.curve_steps[0], curve_hi=sc.curve_steps[1],
        accel_steps=max(round(sc.accel_duration / sc.dt), 1),
        mu_with_curve=int(sc.mu_step_with_curve), nroads=len(sc.roads),
        S=S, H=H, Hu=Hu, ny=S * (H + 1), dim=S * (H + 1) + Hu,
        wr=sc.max_curve_events + 1, wm=sc.mu_steps[1] + 2, M=M,
    )  # fmt: skip
    tail = {
        "at_roads": [ROAD_TYPES.index(r) for r in sc.roads],
        "at_src": [_O_INFO[s.source] for s in table],
        "at_obs_sig": [names.index(s.name) for s in obs],
    }
    ci_list = [ci[k] for k in CI_LAYOUT]
    for key, vals in tail.items():
        ci_list[CI_LAYOUT.index(key)] = len(ci_list)
        ci_list += vals
    return (np.concatenate([np.array(cf), NOISE_TABLE]), np.array(ci_list, dtype=np.int64),
            names)  # fmt: skip


def pack_step(G: np.ndarray, C: np.ndarray, d_s: float, d_t: float) -> np.ndarray:
    """The kernel's record of one step matrix: the structural nonzeros of the state rows of
    ``G`` (:data:`PACK_COLS`, row by row) and the ``ay_S`` row of ``C`` at beta, r,
    delta_f. Raises ``RuntimeError`` if an entry assumed zero is not exactly zero, or if
    ``C`` is not the output map the kernel evaluates (copies of states, ``dy_CG +- d dpsi``).
    """
    d_s, d_t = cache_key(d_s), cache_key(d_t)  # as the cached matrices were built with them
    rec = np.zeros(NP)
    p = 0
    for r, cols in enumerate(PACK_COLS):
        rest = np.delete(G[r], cols)
        if np.any(rest != 0.0):
            raise RuntimeError(f"step matrix row {r}: nonzero outside columns {cols}")
        rec[p : p + len(cols)] = G[r, list(cols)]
        p += len(cols)
    expected = np.zeros((len(STEP_OUTPUTS), N_STATES))
    expected[0, 2:4] = d_s, 1.0
    expected[1, 2:4] = -d_t, 1.0
    for r, col in ((2, 3), (3, 2), (4, 1), (5, 0), (7, 4)):
        expected[r, col] = 1.0
    ay = STEP_OUTPUTS.index("ay_S")
    expected[ay, [0, 1, 4]] = C[ay, [0, 1, 4]]
    if not np.array_equal(C, expected):
        raise RuntimeError("output matrix differs from the kernel's output map")
    rec[P_AY : P_AY + 3] = C[ay, [0, 1, 4]]
    return rec


class _MatrixTable:
    """The distinct step records (:func:`pack_step`) ``P``, hashed by (v, mu, bw) in ``H``
    (rows ``(v, mu, bw, index)``, open addressing, NaN v: empty)."""

    _LIMIT = 65536  # entries; beyond, the table is rebuilt from the keys in use

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self._alloc(64)

    def _alloc(self, cap: int) -> None:
        self.P = np.zeros((cap, NP))
        self.keys = np.zeros((cap, 3))
        self.H = np.full((4 * cap, 4), np.nan)
        self.count = 0

    def _grow(self) -> None:
        P, keys, n = self.P, self.keys, self.count
        self._alloc(2 * len(P))
        self.P[:n], self.keys[:n] = P[:n], keys[:n]
        self.count = n
        for j in range(n):
            _insert(self.H, *keys[j], j)

    def index(self, v: float, mu: float, bw: float) -> int:
        """Table index of the key, computing the matrices if new."""
        j = _find(self.H, v, mu, bw)
        if j >= 0:
            return int(j)
        if self.count == len(self.P):
            self._grow()
        j = self.count
        sc = self.sc
        self.P[j] = pack_step(step_matrix(v, mu, bw, sc.dt, sc.d_s, sc.d_t),
                              output_matrix(v, mu, bw, sc.d_s, sc.d_t), sc.d_s, sc.d_t)  # fmt: skip
        self.keys[j] = (v, mu, bw)
        _insert(self.H, v, mu, bw, j)
        self.count = j + 1
        return j

    def fill(self, F: np.ndarray, I: np.ndarray, rows: np.ndarray) -> None:
        """Set the matrix index of ``rows`` (after a miss), pruning an oversized table."""
        if self.count + len(rows) > self._LIMIT:
            live = np.setdiff1d(np.arange(len(F)), rows)
            keys = {tuple(k) for k in F[live][:, [F_V, F_MU, F_BW]].tolist()}
            self._alloc(64)
            for k in keys:
                self.index(*k)
            for i in live.tolist():
                I[i, I_MAT] = self.index(F[i, F_V], F[i, F_MU], F[i, F_BW])
        for i in rows.tolist():
            I[i, I_MAT] = self.index(F[i, F_V], F[i, F_MU], F[i, F_BW])


class Batch:
    """State and compiled step of ``n`` lane-keeping envs of one scenario.

    Per env one row of :attr:`f` (float64): the columns :data:`F_LAYOUT`, then the values
    of its curvature and mu events (``wr`` and ``wm`` columns); one row of :attr:`buf`
    (float32): the observation register (the last observation); one row of :attr:`i`
    (int64): :data:`I_LAYOUT`, then the steps of those events (padded with :data:`NEVER`);
    one row of :attr:`rng` (uint64): :data:`U_LAYOUT`.

    Parameters
    ----------
    scenario : Scenario
    n : int
        Number of envs.
    parallel_from : int
        From this batch size on, the envs are split into ``threads`` ranges stepped in
        parallel threads (the kernel releases the GIL).
    threads : int, optional
        Number of threads (default: the CPUs available to the process).
    """

    def __init__(
        self, scenario: Scenario, n: int, parallel_from: int = 2048, threads: int | None = None
    ) -> None:
        self.scenario = sc = scenario
        self.n = n
        self.cf, self.ci, self.measured = _constants(sc)
        #: Rows of the output block: :data:`INFO`, the reward, the measurements.
        self.out_rows = O_MEAS + len(self.measured)
        self.dim = int(self.ci[K_DIM])
        w = int(self.ci[K_WR] + self.ci[K_WM])
        self.f = np.zeros((n, NF + w))
        self.i = np.zeros((n, NI + w), dtype=np.int64)
        self.i[:, NI:] = NEVER
        self.i[:, I_Q] = self.ci[K_NQB]  # no block yet: nothing to skip at the first reset
        self.rng = np.zeros((n, NU), dtype=np.uint64)
        self.buf = np.zeros((n, self.dim), dtype=np.float32)  # the observation registers
        self.table = _MatrixTable(sc)
        t = threads if threads is not None else len(os.sched_getaffinity(0))
        self.threads = max(1, min(int(t), n // 256 or 1)) if n >= parallel_from else 1
        self._pool: ThreadPoolExecutor | None = None
        self._a1 = np.zeros(1)  # the action of step_one
        self._step1 = None  # step_one's compiled step_range and the tables it saw
        self._step1_tables: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ generators
    def close(self) -> None:
        """Stop the worker threads (if any)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def set_state(self, i: int, gen: np.random.Generator) -> None:
        """Load env ``i``'s stream from a numpy PCG64 generator (e.g. after seeding)."""
        st = gen.bit_generator.state
        if st["bit_generator"] != "PCG64":
            raise ValueError(f"np_random must use PCG64, got {st['bit_generator']}")
        s, inc = st["state"]["state"], st["state"]["inc"]
        m = (1 << 64) - 1
        self.rng[i, :4] = (s >> 64, s & m, inc >> 64, inc & m)
        self.i[i, I_Q] = self.ci[K_NQB]
        self.i[i, I_NLEFT] = 0

    def store_state(self, i: int, gen: np.random.Generator) -> None:
        """Write env ``i``'s stream position back into a numpy PCG64 generator."""
        bg = gen.bit_generator
        st = bg.state
        r = [int(x) for x in self.rng[i, :4]]
        st["state"] = {"state": (r[0] << 64) | r[1], "inc": (r[2] << 64) | r[3]}
        bg.state = st

    # ------------------------------------------------------------------ episodes
    def episode(self, i: int) -> Episode:
        """Env ``i``'s current episode as an :class:`Episode`."""
        f, it = self.f[i].tolist(), self.i[i].tolist()
        wr, wm = int(self.ci[K_WR]), int(self.ci[K_WM])
        t, x = it[NI : NI + wr + wm], f[NF : NF + wr + wm]
        rho = tuple((k, v) for k, v in zip(t[:wr], x[:wr], strict=True) if k != NEVER)
        mu = tuple((k, v) for k, v in zip(t[wr:], x[wr:], strict=True) if k != NEVER)
        return Episode(
            v0=f[F_V0], accel=f[F_ACCEL], accel_start=it[I_ASTART], accel_end=it[I_AEND],
            bandwidth_hz=f[F_BW], mu0=f[F_MU0], dy0=f[F_DY0], rho_events=rho, mu_events=mu,
            road=ROAD_TYPES[it[I_ROAD]],
        )  # fmt: skip

    def set_episode(self, i: int, ep: Episode) -> None:
        """Write an episode (e.g. changed by reset options) into env ``i``'s tables."""
        wr, wm = int(self.ci[K_WR]), int(self.ci[K_WM])
        if len(ep.rho_events) + 1 > wr or len(ep.mu_events) + 1 > wm:
            self._widen(max(wr, len(ep.rho_events) + 1), max(wm, len(ep.mu_events) + 1))
            wr, wm = int(self.ci[K_WR]), int(self.ci[K_WM])
        self.f[i, [F_V0, F_MU0, F_BW, F_ACCEL, F_DY0]] = (
            ep.v0, ep.mu0, ep.bandwidth_hz, ep.accel, ep.dy0)  # fmt: skip
        self.i[i, [I_ASTART, I_AEND, I_ROAD]] = (
            ep.accel_start, ep.accel_end, ROAD_TYPES.index(ep.road))  # fmt: skip
        self.i[i, NI : NI + wr + wm], self.f[i, NF : NF + wr + wm] = NEVER, 0.0
        for off, evs in ((0, ep.rho_events), (wr, ep.mu_events)):
            for j, (k, val) in enumerate(evs):
                self.i[i, NI + off + j], self.f[i, NF + off + j] = k, val

    def _widen(self, wr: int, wm: int) -> None:
        """Widen the event columns to ``wr`` curvature and ``wm`` mu events."""
        owr, owm = int(self.ci[K_WR]), int(self.ci[K_WM])
        f = np.zeros((self.n, NF + wr + wm))
        it = np.full((self.n, NI + wr + wm), NEVER, dtype=np.int64)
        f[:, :NF], it[:, :NI] = self.f[:, :NF], self.i[:, :NI]
        for new, old, w in ((0, 0, owr), (wr, owr, owm)):
            f[:, NF + new : NF + new + w] = self.f[:, NF + old : NF + old + w]
            it[:, NI + new : NI + new + w] = self.i[:, NI + old : NI + old + w]
        self.f, self.i = f, it
        self.ci[K_WR], self.ci[K_WM] = wr, wm

    # ------------------------------------------------------------------ reset / step
    def new_outputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fresh (uninitialized) observation, output and done blocks."""
        n = self.n
        return (
            np.empty((n, self.dim), dtype=np.float32),
            np.empty((self.out_rows, n)),
            np.empty((2, n), dtype=bool),
        )

    def reset(self, idx: np.ndarray, options_fn=None, outputs=None):
        """Start new episodes in the envs ``idx`` (int64 array); returns the output blocks.

        ``options_fn(i, episode) -> episode`` may change the drawn episodes (reset options).
        """
        obs, out, done = outputs if outputs is not None else self.new_outputs()
        _sample_rows(idx, self.f, self.i, self.rng, self.cf, self.ci)
        if options_fn is not None:
            for i in idx.tolist():
                self.set_episode(i, options_fn(i, self.episode(i)))
        f, it, cf, ci, t = self.f, self.i, self.cf, self.ci, self.table
        if _begin_rows(idx, f, it, t.H, cf, ci):
            t.fill(f, it, idx[it[idx, I_PEND] != 0])
        _first_rows(idx, f, it, self.rng, t.P, cf, ci, self.buf, obs, out, done)
        return obs, out, done

    def step(self, actions: np.ndarray, mode: int = MODE_NONE, outputs=None):
        """One step of all envs (``actions`` float64 (n,), finite); returns the blocks
        ``(obs, out, done)``; ``mode`` :data:`MODE_NEXT_STEP` resets the envs that ended
        at the previous step instead of stepping them (their action is ignored).

        ``outputs``: the ``(obs, out, done)`` blocks to write (default: fresh ones).
        """
        obs, out, done = outputs if outputs is not None else self.new_outputs()
        t = self.table
        args = (actions, mode, self.f, self.i, self.rng, t.P, self.cf, self.ci, t.H, self.buf,
                obs, out, done)  # fmt: skip
        if self.threads == 1:
            nmiss = step_range(0, self.n, *args)
        else:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads - 1)
            cuts = np.linspace(0, self.n, self.threads + 1).astype(int).tolist()
            futs = [self._pool.submit(step_range, cuts[j], cuts[j + 1], *args)
                    for j in range(1, self.threads)]  # fmt: skip
            nmiss = step_range(0, cuts[1], *args)
            nmiss += sum(f.result() for f in futs)
        if nmiss:
            self._after_misses(obs, out, done)
        return obs, out, done

    def step_one(self, action: float, obs, out, done) -> None:
        """:meth:`step` of a batch of one env (the single env's step, its Python overhead cut
        to the one compiled call): ``action`` a finite float, the blocks written in place."""
        t = self.table
        self._a1[0] = action
        args = (0, 1, self._a1, MODE_NONE, self.f, self.i, self.rng, t.P, self.cf, self.ci, t.H,
                self.buf, obs, out, done)  # fmt: skip
        if self._step1 is None or t.P is not self._step1_tables[0] or t.H is not \
                self._step1_tables[1]:  # fmt: skip
            nmiss = step_range(*args)  # compiles or loads the overload for these types
            # its compiled entry point, without the dispatcher's type resolution (a third
            # of the call's cost); the arrays keep their types: obs is always a fresh
            # (1, dim) float32 block, the others are this batch's own, and the table's two
            # (reallocated when it grows) are checked by identity
            self._step1 = step_range.get_overload(tuple(numba.typeof(x) for x in args))
            self._step1_tables = (t.P, t.H)
        else:
            nmiss = self._step1(*args)
        if nmiss:
            self._after_misses(obs, out, done)

    def _after_misses(self, obs, out, done) -> None:
        """Table the new matrices of this step; finish the resets that waited for one."""
        t = self.table
        pend = self.i[:, I_PEND]
        rows = np.flatnonzero(pend)
        t.fill(self.f, self.i, rows)
        firsts = rows[pend[rows] == PEND_FIRST]
        self.i[rows, I_PEND] = 0
        if len(firsts):
            _first_rows(firsts, self.f, self.i, self.rng, t.P, self.cf, self.ci, self.buf, obs,
                        out, done)  # fmt: skip


def seeded_generators(seeds: Sequence[int | None]) -> list[np.random.Generator]:
    """gymnasium's ``seeding.np_random`` generators for the given seeds."""
    from gymnasium.utils import seeding

    return [seeding.np_random(None if s is None else int(s))[0] for s in seeds]
