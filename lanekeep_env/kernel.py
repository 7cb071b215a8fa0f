"""The compiled step of N lane-keeping envs: the one implementation of the env step.

One numba kernel advances every env of a batch by one step, in passes over chunks of
:data:`CH` envs (:func:`step_range`): the angle and rate limits of the command, the exact
ZOH step ``x <- [Phi Gamma] [x; delta; rho_ref]`` (the state rows of
:func:`lanekeep_env.discretize.step_matrix` without their structural zeros, 41 of 63
entries: :func:`pack_step`; each env holds a copy of its matrix's record, taken from a
table of the distinct ``(v, mu, bandwidth)`` matrices when it changes), the outputs ``y = C x``
(D = 0: copies of states, ``dy_CG +- d dpsi``, three terms for ``ay_S``), the event walk
(curvature and mu steps, speed ramp), the reward (:mod:`lanekeep_env.reward`), the noisy
measurements of the signal table (:mod:`lanekeep_env.signals`, noise as in
:mod:`lanekeep_env.sensors`), the observation (defined by
:class:`~lanekeep_env.observation.ObservationBuilder`; each env keeps its last observation
in a row of :attr:`Batch.ring`, shifted by a lag at each step), termination (lane departure of
the point ``d_lane`` ahead of the CG: ``|dy_CG + d_lane dpsi| > lane_margin``, from the
new state), truncation and, for the vector env, the autoreset. Episodes are drawn here
too (:func:`sample_into`). :class:`LaneKeepEnv` runs it with N = 1,
:class:`LaneKeepVectorEnv` with N envs (threads over chunks for large N), so the two are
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

Layout: the columns of the per-env arrays and of the constants are named in declarative
tables (:data:`F_LAYOUT`, :data:`I_LAYOUT`, :data:`U_LAYOUT`, :data:`CF_FIELDS`,
:data:`CI_LAYOUT`); the column constants ``F_*``, ``I_*``, ``U_*``, ``C_*``, ``K_*`` are
looked up in them by name (numba reads them as compile-time constants). The per-env
arrays are structures of arrays by chunk: row ``c`` of :attr:`Batch.f` holds chunk ``c``,
column ``j`` of its env ``l`` at ``j CH + l`` (see :class:`Batch`). The per-step outputs go
to a fresh block whose rows are :data:`INFO`, the reward (:data:`O_REW`) and the
measurements (from :data:`O_MEAS`).

Speed (``benchmarks/env_throughput.py``): the passes of a chunk are loops over its envs
whose columns lie at compile-time distances, so that LLVM vectorizes them (4 envs per
AVX2 instruction); their values are the expressions of a scalar step, in the same order
(no reassociation, no FMA contraction), so that vectorizing changes no result. What stays
scalar: the events and resets (per env, when due), the noise-table lookups (gathers from
a table of 32 KB) and the stores of the new measurements into the observations (an
env's observation is a row; its older lags are a contiguous copy of the last one's). For a
few envs (the single env) the copies run env by env. The
single env's step is dominated by the call: numba checks and unboxes each array argument,
so the call takes few arrays. The streams are columns of the int array, the matrix table
is one array, the terminations, truncations and actions are rows of the output block, and
the threads' scratch lives at the end of the constant arrays. The functions are compiled
without numba's reference counting (``_nrt=False``: none allocates an array; slices and
views are borrowed): with it, every call of a function that takes arrays (the resets,
the events) paid two atomic operations per array, about 65 ns per call with four
arrays.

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
from numba import njit

from . import signals
from .discretize import N_STATES, STEP_OUTPUTS, cache_key, output_matrix, step_matrix
from .plant import PLANT_STATES
from .reward import ACC_REF, DY_REF, JERK_REF, RATE_REF
from .road import A_REF_MAX, ROAD_TYPES
from .scenarios import Episode, Scenario
from .sensors import NOISE_QUANTILES, NOISE_SHIFT, block_rows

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
F_LAYOUT = (
    *PLANT_STATES,
    "delta",
    "cmd",
    "ay",
    "v",
    "mu",
    "rho",
    "v0",
    "mu0",
    "accel",
    "bw",
    "dy0",
)
F_DELTA, F_CMD, F_AY, F_V, F_MU, F_RHO = _cols(F_LAYOUT, "delta", "cmd", "ay", "v", "mu", "rho")
F_V0, F_MU0, F_ACCEL, F_BW, F_DY0 = _cols(F_LAYOUT, "v0", "mu0", "accel", "bw", "dy0")
_DYCG = F_LAYOUT.index("dy_CG")
NF = len(F_LAYOUT)
#: Columns of a row of :attr:`Batch.i` (int64): step k, next curvature / mu event, step
#: of the next event, start / end step of the speed ramp, matrix index, road code, noise
#: quarter in the block, quarters buffered, pending matrix lookup, episode done.
I_LAYOUT = ("k", "ir", "imu", "next", "astart", "aend", "mat", "road", "q", "nleft", "pend", "done")
I_K, I_IR, I_IMU, I_NEXT, I_ASTART, I_AEND = _cols(
    I_LAYOUT, "k", "ir", "imu", "next", "astart", "aend"
)
I_MAT, I_ROAD, I_Q, I_NLEFT, I_PEND, I_DONE = _cols(
    I_LAYOUT, "mat", "road", "q", "nleft", "pend", "done"
)
NIL = len(I_LAYOUT)
#: Columns of a row of :attr:`Batch.rng` (uint64): PCG64 state and increment (high, low
#: words), the raw draw whose 16-bit quarters are being used.
U_LAYOUT = ("state_hi", "state_lo", "inc_hi", "inc_lo", "buf")
NU = len(U_LAYOUT)
#: The stream columns are columns of :attr:`Batch.i` after :data:`I_LAYOUT` (held as the
#: int64 of their bits; the kernel reads them through a uint64 view, :attr:`Batch.rng`),
#: then the event steps (from :data:`NI`).
U_SHI, U_SLO, U_IHI, U_ILO, U_BUF = (NIL + c for c in _cols(U_LAYOUT, *U_LAYOUT))
NI = NIL + NU
PEND_MATRIX, PEND_FIRST = 1, 2  # missing matrix for the next step / at reset

# ---------------------------------------------------------------- packed step record
#: Structurally nonzero columns of each state row of ``step_matrix`` (states, delta, rho):
#: beta and r do not see dpsi, dy_CG, rho; dpsi not dy_CG; the actuator only itself, delta.
PACK_COLS = (
    (0, 1, 4, 5, 6, 7),
    (0, 1, 4, 5, 6, 7),
    (0, 1, 2, 4, 5, 6, 7, 8),
    tuple(range(9)),
    (4, 5, 6, 7),
    (4, 5, 6, 7),
    (4, 5, 6, 7),
)
P_AY = sum(len(c) for c in PACK_COLS)  # 41: then the C row of ay_S at beta, r, delta_f
NP = 48  # record length (6 cache lines)
NPR = P_AY + 3  # entries of a record the step reads (44)
#: First column of an env's copy of its step record in :attr:`Batch.f`, and of its events.
F_P = NF
FE = NF + NPR

# ---------------------------------------------------------------- chunked columns
#: Envs per chunk. The per-env arrays are stored by chunks of CH envs, column-major
#: within a chunk (structure of arrays): column ``c`` of env ``i`` is at the flat index
#: ``(i // CH) ncol CH + c CH + i % CH``. The step then runs each of its passes over the
#: CH envs of a chunk as a loop over contiguous columns at compile-time distances, which
#: LLVM vectorizes. 32 envs (256 bytes per float column, a chunk's float columns about
#: 17 KB) keep a chunk's columns, outputs and observations in the L1 cache through its
#: passes: in in-process A/Bs of the kernel (N = 1024, one thread, six runs in both
#: orders), 1-7 % faster than 64 envs (about 4 % on average); 16 envs were 4 % slower (each
#: pass's loop set-up).
CH = 32


def chunks(n: int) -> int:
    """Chunks of :data:`CH` envs that hold ``n`` envs."""
    return -(-n // CH)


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
    CF_LAYOUT, "inv_dy", "inv_acc", "inv_jerk", "inv_rate", "inv_dmax"
)
C_VLO, C_VHI, C_VGRID, C_MULO, C_MUHI, C_MUGRID, C_BWLO, C_BWHI, C_BWGRID = _cols(
    CF_LAYOUT, "v_lo", "v_hi", "v_grid", "mu_lo", "mu_hi", "mu_grid", "bw_lo", "bw_hi", "bw_grid"
)
C_APROB, C_ALO, C_AHI, C_EVLO, C_EVHI, C_DY0MAX, C_CSCALE, C_AREF = _cols(
    CF_LAYOUT,
    "accel_prob",
    "accel_lo",
    "accel_hi",
    "event_lo",
    "event_hi",
    "dy0_max",
    "curve_scale",
    "a_ref",
)
C_VBLO, C_VBHI, C_VRGRID, C_DLANE, C_DS, C_DTAIL = _cols(
    CF_LAYOUT, "vb_lo", "vb_hi", "v_ramp_grid", "d_lane", "d_s", "d_t"
)
#: The integer constants of a scenario, :attr:`Batch.ci` (int64) by name: episode steps,
#: noise quarters and raw draws per block, uniforms per episode, event counts, speed-ramp
#: steps, the observation's sizes (S signals, H, H_u, measurement part, dim), the event
#: table widths, the grid sizes and table offsets of v, mu and bandwidth, the measured
#: signals M, then the offsets of the variable parts: noise stds (M, in ``cf``), noise
#: table (``cf``), observation offsets and inverse scales (S, ``cf``), road codes
#: (``ci``), info rows of the measured sources (M, ``ci``), measured index of each
#: observed signal (S, ``ci``).
CI_LAYOUT = (
    "steps",
    "nqb",
    "nraw",
    "nunif",
    "max_curve",
    "mu_lo",
    "mu_hi",
    "curve_lo",
    "curve_hi",
    "accel_steps",
    "mu_with_curve",
    "nroads",
    "S",
    "H",
    "Hu",
    "dim",
    "ny",
    "wr",
    "wm",
    "v_n",
    "v_tab",
    "mu_n",
    "mu_tab",
    "bw_n",
    "bw_tab",
    "M",
    "ncf",
    "nci",
    "nr",
    "wf",
    "nwf",
    "wi",
    "nwi",
    "at_std",
    "at_noise",
    "at_obs_off",
    "at_obs_inv",
    "at_roads",
    "at_src",
    "at_obs_sig",
    "at_jump",
)
K_STEPS, K_NQB, K_NRAW, K_NUNIF, K_MCURVE, K_MULO, K_MUHI, K_CSLO, K_CSHI = _cols(
    CI_LAYOUT,
    "steps",
    "nqb",
    "nraw",
    "nunif",
    "max_curve",
    "mu_lo",
    "mu_hi",
    "curve_lo",
    "curve_hi",
)
K_ADUR, K_WCURVE, K_NROADS, K_S, K_H, K_HU, K_DIM, K_NY, K_WR, K_WM = _cols(
    CI_LAYOUT, "accel_steps", "mu_with_curve", "nroads", "S", "H", "Hu", "dim", "ny", "wr", "wm"
)
K_VN, K_VTAB, K_MUN, K_MUTAB, K_BWN, K_BWTAB, K_M = _cols(
    CI_LAYOUT, "v_n", "v_tab", "mu_n", "mu_tab", "bw_n", "bw_tab", "M"
)
K_NCF, K_NCI, K_NR = _cols(CI_LAYOUT, "ncf", "nci", "nr")
K_WF, K_NWF, K_WI, K_NWI = _cols(CI_LAYOUT, "wf", "nwf", "wi", "nwi")
K_STD, K_NOISE, K_OBSOFF, K_OBSINV, K_ROADS, K_SRC, K_OBSSIG, K_JUMP = _cols(
    CI_LAYOUT,
    "at_std",
    "at_noise",
    "at_obs_off",
    "at_obs_inv",
    "at_roads",
    "at_src",
    "at_obs_sig",
    "at_jump",
)
_ROAD_STRAIGHT, _ROAD_STEPS, _ROAD_REVERSAL = _cols(ROAD_TYPES, "straight", "steps", "reversal")
_TAB_MAX = 1 << 20  # largest precomputed grid table of a drawn value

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
_FMAX = np.finfo(np.float64).max


@njit(cache=True, _nrt=False, inline="always")
def _mul64(a, b):
    """Full 128-bit product of two uint64 as (high, low)."""
    a0, a1 = a & _M32, a >> _S32
    b0, b1 = b & _M32, b >> _S32
    p0, p1, p2, p3 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p0 >> _S32) + (p1 & _M32) + (p2 & _M32)
    return p3 + (p1 >> _S32) + (p2 >> _S32) + (mid >> _S32), (p0 & _M32) | (mid << _S32)


@njit(cache=True, _nrt=False, inline="always")
def _mul128(ah, al, bh, bl):
    """(a * b) mod 2^128 of 128-bit values given as (high, low)."""
    h, lo = _mul64(al, bl)
    return h + al * bh + ah * bl, lo


@njit(cache=True, _nrt=False, inline="always")
def _add128(ah, al, bh, bl):
    lo = al + bl
    return ah + bh + (_ONE if lo < al else _ZERO), lo


@njit(cache=True, _nrt=False, inline="always")
def _pcg_next(sh, sl, ih, il):
    """numpy's ``PCG64.next_uint64`` on scalars: the new state (high, low) and the output
    (LCG step, then the XSL-RR output of the new state)."""
    h, lo = _mul128(sh, sl, _MULT_HI, _MULT_LO)
    h, lo = _add128(h, lo, ih, il)
    x = h ^ lo
    rot = h >> _S58
    return h, lo, (x >> rot) | (x << ((_S64 - rot) & _S63))


@njit(cache=True, _nrt=False, inline="always")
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


@njit(cache=True, _nrt=False, inline="always")
def _next64(U, i):
    """:func:`_pcg_next` of env ``i``'s stream."""
    c_, l_ = i // CH, i % CH
    h, lo, out = _pcg_next(
        U[c_, l_ + U_SHI * CH],
        U[c_, l_ + U_SLO * CH],
        U[c_, l_ + U_IHI * CH],
        U[c_, l_ + U_ILO * CH],
    )
    U[c_, l_ + U_SHI * CH], U[c_, l_ + U_SLO * CH] = h, lo
    return out


@njit(cache=True, _nrt=False)
def _uniform(U, i):
    return np.float64(_next64(U, i) >> _S11) * _TWO_M53


@njit(cache=True, _nrt=False, inline="always")
def _skip(U, i, CI, d):
    """``PCG64.advance(d)`` for ``0 <= d <= nraw`` (the jumps past a noise block) from the
    table of :func:`_jump_table`: the state ``MULT^d s + (MULT^(d-1) + ... + 1) inc``, two
    128-bit products."""
    c_, l_ = i // CH, i % CH
    t = CI[K_JUMP] + 4 * d
    ah, al, sh, sl = (
        np.uint64(CI[t]),
        np.uint64(CI[t + 1]),
        np.uint64(CI[t + 2]),
        np.uint64(CI[t + 3]),
    )
    h, lo = _mul128(ah, al, U[c_, l_ + U_SHI * CH], U[c_, l_ + U_SLO * CH])
    th, tl = _mul128(sh, sl, U[c_, l_ + U_IHI * CH], U[c_, l_ + U_ILO * CH])
    U[c_, l_ + U_SHI * CH], U[c_, l_ + U_SLO * CH] = _add128(h, lo, th, tl)


def _jump_table(n: int) -> list[int]:
    """For ``d = 0..n`` the PCG64 multiplier ``MULT^d`` and increment factor ``MULT^(d-1) +
    ... + 1`` (mod 2^128) as the int64 bits of their (high, low) words: the jumps of
    :func:`_skip`."""
    mult = (int(_MULT_HI) << 64) | int(_MULT_LO)
    m128, m64 = (1 << 128) - 1, (1 << 64) - 1
    a, f, out = 1, 0, []
    for _ in range(n + 1):
        for w in (a >> 64, a & m64, f >> 64, f & m64):
            out.append(w - (1 << 64) if w >= 1 << 63 else w)
        a, f = (a * mult) & m128, (f * mult + 1) & m128
    return out


# ---------------------------------------------------------------- matrix table (hash)
@njit(cache=True, _nrt=False, inline="always")
def _hash(v, mu, bw, mask):
    h = np.int64(v * 1e6) * 73856093 ^ np.int64(mu * 1e6) * 19349663
    return (h ^ np.int64(bw * 1e6) * 83492791) & mask


@njit(cache=True, _nrt=False)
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


@njit(cache=True, _nrt=False)
def _insert(H, v, mu, bw, idx):
    mask = H.shape[0] - 1
    h = _hash(v, mu, bw, mask)
    while H[h, 0] == H[h, 0]:
        h = (h + 1) & mask
    H[h, 0], H[h, 1], H[h, 2], H[h, 3] = v, mu, bw, idx


@njit(cache=True, _nrt=False, inline="always")
def _table_views(T):
    """The step records ``P`` (cap, NP) and the hash rows ``H`` (4 cap, 4) of the table
    array ``T`` of :class:`_MatrixTable` (H first)."""
    cap = T.shape[0] // (16 + NP)
    return T[16 * cap :].reshape((cap, NP)), T[: 16 * cap].reshape((4 * cap, 4))


@njit(cache=True, _nrt=False)
def _lookup(i, F, I, P, H, CI):
    """Set env ``i``'s matrix index for its current (v, mu, bw) and copy its step record
    into the env's columns; False if not tabled."""
    c_, l_ = i // CH, i % CH
    m = _find(H, F[c_, l_ + F_V * CH], F[c_, l_ + F_MU * CH], F[c_, l_ + F_BW * CH])
    if m < 0:
        return False
    I[c_, l_ + I_MAT * CH] = m
    for j in range(NPR):
        F[c_, l_ + (F_P + j) * CH] = P[m, j]
    return True


@njit(cache=True, _nrt=False)
def _load_records(rows, F, I, P, CI):
    """Copy the step records of their matrix indices into the columns of the envs ``rows``."""
    for i in rows:
        c_, l_ = i // CH, i % CH
        m = I[c_, l_ + I_MAT * CH]
        for j in range(NPR):
            F[c_, l_ + (F_P + j) * CH] = P[m, j]


# ---------------------------------------------------------------- episodes
@njit(cache=True, _nrt=False, inline="always")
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


@njit(cache=True, _nrt=False, inline="always")
def _step_of(t, dt, last):
    return min(max(np.int64(np.rint(t / dt)), 1), last)


@njit(cache=True, _nrt=False)
def sample_into(i, F, I, U, CF, CI, W):
    """Draw env ``i``'s next episode into its rows from ``n_uniforms`` uniforms of its
    stream: speed, adhesion, bandwidth, road, curvature and mu events, speed ramp, offset.

    First jumps the stream past the unused rest of the current noise block. ``W`` is
    scratch of at least :func:`work_sizes` ``[0]`` floats.
    """
    c_, l_ = i // CH, i % CH
    used = (I[c_, l_ + I_Q * CH] + 3) // 4
    if CI[K_NRAW] > used:
        _skip(U, i, CI, CI[K_NRAW] - used)
    I[c_, l_ + I_Q * CH] = 0
    I[c_, l_ + I_NLEFT * CH] = 0
    nu = CI[K_NUNIF]
    u = W[:nu]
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
    times = W[nu:]
    for j in range(nc):  # sorted event times (insertion sort)
        t = ev_lo + u[10 + j] * (ev_hi - ev_lo)
        p = j
        while p > 0 and times[p - 1] > t:
            times[p] = times[p - 1]
            p -= 1
        times[p] = t
    rho = CF[C_CSCALE] * CF[C_AREF] / (v0 * v0)
    for j in range(wr):
        I[c_, l_ + (NI + j) * CH] = NEVER
        F[c_, l_ + (FE + j) * CH] = 0.0
    if road == _ROAD_STEPS:
        for j in range(nc):
            s = 1.0 if u[10 + m + j] < 0.5 else -1.0
            I[c_, l_ + (NI + j) * CH] = _step_of(times[j], dt, last)
            F[c_, l_ + (FE + j) * CH] = s * rho if j % 2 == 0 else 0.0
    elif road == _ROAD_REVERSAL:
        s = 1.0 if u[10 + m] < 0.5 else -1.0
        I[c_, l_ + (NI + 0) * CH] = _step_of(times[0], dt, last)
        F[c_, l_ + (FE + 0) * CH] = s * rho
        I[c_, l_ + (NI + 1) * CH] = _step_of(times[1], dt, last)
        F[c_, l_ + (FE + 1) * CH] = -s * rho
    base = 10 + 2 * m
    mu_lo, mu_hi = CI[K_MULO], CI[K_MUHI]
    n_mu = mu_lo + min(np.int64(u[base] * (mu_hi - mu_lo + 1)), mu_hi - mu_lo)
    for j in range(wm):
        I[c_, l_ + (NI + wr + j) * CH] = NEVER
        F[c_, l_ + (FE + wr + j) * CH] = 0.0
    n_ev = 0
    for j in range(n_mu + 1):
        if j < n_mu:
            tk = _step_of(ev_lo + u[base + 1 + j] * (ev_hi - ev_lo), dt, last)
            uv = u[base + 1 + mu_hi + j]
        elif CI[K_WCURVE] != 0 and nc > 0:  # one more step with the last curvature step
            tk = I[c_, l_ + (NI + nc - 1) * CH]
            uv = u[nu - 1]
        else:
            break
        val = _draw_value(CF, CF[C_MULO], CF[C_MUHI], CF[C_MUGRID], CI[K_MUN], CI[K_MUTAB], uv)
        p = n_ev  # insertion, sorted by (step, value) as Python's sorted() of pairs
        while p > 0 and (
            I[c_, l_ + (NI + wr + p - 1) * CH] > tk
            or (
                I[c_, l_ + (NI + wr + p - 1) * CH] == tk
                and F[c_, l_ + (FE + wr + p - 1) * CH] > val
            )
        ):
            I[c_, l_ + (NI + wr + p) * CH] = I[c_, l_ + (NI + wr + p - 1) * CH]
            F[c_, l_ + (FE + wr + p) * CH] = F[c_, l_ + (FE + wr + p - 1) * CH]
            p -= 1
        I[c_, l_ + (NI + wr + p) * CH] = tk
        F[c_, l_ + (FE + wr + p) * CH] = val
        n_ev += 1
    F[c_, l_ + F_V0 * CH], F[c_, l_ + F_MU0 * CH], F[c_, l_ + F_BW * CH] = v0, mu0, bw
    F[c_, l_ + F_ACCEL * CH], F[c_, l_ + F_DY0 * CH] = accel, dy0
    I[c_, l_ + I_ASTART * CH], I[c_, l_ + I_AEND * CH], I[c_, l_ + I_ROAD * CH] = (
        a_start,
        a_end,
        road,
    )


@njit(cache=True, _nrt=False)
def _advance(i, k, F, I, CF, CI):
    """Apply the events of step ``k`` to env ``i`` (curvature and mu steps due, the speed
    on the ramp); True if its plant matrix changes (mu or v)."""
    c_, l_ = i // CH, i % CH
    changed = False
    if k >= I[c_, l_ + I_NEXT * CH]:
        wr = CI[K_WR]
        ir = I[c_, l_ + I_IR * CH]
        while I[c_, l_ + (NI + ir) * CH] <= k:
            F[c_, l_ + F_RHO * CH] = F[c_, l_ + (FE + ir) * CH]
            ir += 1
        imu = I[c_, l_ + I_IMU * CH]
        while I[c_, l_ + (NI + wr + imu) * CH] <= k:
            F[c_, l_ + F_MU * CH] = F[c_, l_ + (FE + wr + imu) * CH]
            imu += 1
            changed = True
        I[c_, l_ + I_IR * CH], I[c_, l_ + I_IMU * CH] = ir, imu
        I[c_, l_ + I_NEXT * CH] = min(I[c_, l_ + (NI + ir) * CH], I[c_, l_ + (NI + wr + imu) * CH])
    accel = F[c_, l_ + F_ACCEL * CH]
    if accel != 0.0 and I[c_, l_ + I_ASTART * CH] <= k <= I[c_, l_ + I_AEND * CH]:
        t = (min(k, I[c_, l_ + I_AEND * CH]) - I[c_, l_ + I_ASTART * CH]) * CF[
            C_DT
        ]  # scenarios.ramp_speed
        g = CF[C_VRGRID]
        v = min(max(F[c_, l_ + F_V0 * CH] + accel * t, CF[C_VBLO]), CF[C_VBHI])
        v = np.rint(np.rint(v / g) * g * 1e10) / 1e10
        if v != F[c_, l_ + F_V * CH]:
            F[c_, l_ + F_V * CH] = v
            changed = True
    return changed


@njit(cache=True, _nrt=False)
def begin(i, F, I, P, H, CF, CI):
    """State at step 0 of the drawn episode (events of step 0); False if its matrix is new."""
    c_, l_ = i // CH, i % CH
    for j in range(N_STATES):
        F[c_, l_ + j * CH] = 0.0
    F[c_, l_ + _DYCG * CH] = F[c_, l_ + F_DY0 * CH]
    F[c_, l_ + F_DELTA * CH] = F[c_, l_ + F_CMD * CH] = F[c_, l_ + F_AY * CH] = F[
        c_, l_ + F_RHO * CH
    ] = 0.0
    F[c_, l_ + F_V * CH], F[c_, l_ + F_MU * CH] = F[c_, l_ + F_V0 * CH], F[c_, l_ + F_MU0 * CH]
    wr = CI[K_WR]
    I[c_, l_ + I_K * CH] = I[c_, l_ + I_IR * CH] = I[c_, l_ + I_IMU * CH] = I[
        c_, l_ + I_DONE * CH
    ] = 0
    I[c_, l_ + I_NEXT * CH] = min(I[c_, l_ + (NI + 0) * CH], I[c_, l_ + (NI + wr) * CH])
    _advance(i, 0, F, I, CF, CI)
    if _lookup(i, F, I, P, H, CI):
        I[c_, l_ + I_PEND * CH] = 0
        return True
    I[c_, l_ + I_PEND * CH] = PEND_FIRST
    return False


# ---------------------------------------------------------------- measurement, observation
@njit(cache=True, _nrt=False, inline="always")
def _measure(i, I, U, CF, CI, OUT):
    """The noisy measurements of env ``i`` into ``OUT[O_MEAS:O_MEAS + M, i]``: for each
    signal of the table its source row of ``OUT`` plus one noise table entry times its
    standard deviation (one 16-bit draw per signal, table order)."""
    nqb, nz, std, src = CI[K_NQB], CI[K_NOISE], CI[K_STD], CI[K_SRC]
    c_, l_ = i // CH, i % CH
    q, nl = I[c_, l_ + I_Q * CH], I[c_, l_ + I_NLEFT * CH]
    buf, sh, sl = U[c_, l_ + U_BUF * CH], U[c_, l_ + U_SHI * CH], U[c_, l_ + U_SLO * CH]
    ih, il = U[c_, l_ + U_IHI * CH], U[c_, l_ + U_ILO * CH]
    for j in range(CI[K_M]):
        n, q, nl, buf, sh, sl = _draw16(q, nl, buf, sh, sl, ih, il, nqb)
        OUT[O_MEAS + j, i] = OUT[CI[src + j], i] + CF[nz + (n >> NOISE_SHIFT)] * CF[std + j]
    I[c_, l_ + I_Q * CH], I[c_, l_ + I_NLEFT * CH] = q, nl
    U[c_, l_ + U_SHI * CH], U[c_, l_ + U_SLO * CH], U[c_, l_ + U_BUF * CH] = sh, sl, buf


@njit(cache=True, _nrt=False, inline="always")
def _copy8(D, e, d0, S_, s0, n):
    """``D[e, d0:d0 + n] = S_[e, s0:s0 + n]`` (``e`` uint64) in blocks of 8 entries (one
    vector copy each), then the rest: LLVM vectorizes a plain loop 32 entries at a time, so
    that a row of 20 would be copied entry by entry."""
    n8, ud, us = n & ~7, np.uint64(d0), np.uint64(s0)
    for c8 in range(0, n8, 8):
        u8 = np.uint64(c8)
        for c in range(8):
            D[e, ud + u8 + np.uint64(c)] = S_[e, us + u8 + np.uint64(c)]
    for c in range(n8, n):
        D[e, ud + np.uint64(c)] = S_[e, us + np.uint64(c)]


@njit(cache=True, _nrt=False, inline="always")
def _obs_rows(i, R, OBS, CI):
    """Env ``i``'s observation ``OBS[i]``: its ring row (the observation of the step)."""
    _copy8(OBS, np.uint64(i), 0, R, 0, CI[K_DIM])


@njit(cache=True, _nrt=False, inline="always")
def _ring_reset(i, R, OUT, CF, CI):
    """Env ``i``'s ring at reset: every lag the first normalized measurement, the commands 0."""
    S, H, Hu, ny = CI[K_S], CI[K_H], CI[K_HU], CI[K_NY]
    off, inv, sig = CI[K_OBSOFF], CI[K_OBSINV], CI[K_OBSSIG]
    for s in range(S):
        y = np.float32((OUT[O_MEAS + CI[sig + s], i] - CF[off + s]) * CF[inv + s])
        for lag in range(H + 1):
            R[i, lag * S + s] = y
    for h in range(Hu):
        R[i, ny + h] = 0.0


@njit(cache=True, _nrt=False, inline="always")
def _outputs_at(i, F, CF, CI, OUT):
    """``y = C x`` of the STEP_OUTPUTS of env ``i`` (D = 0) into their rows of ``OUT``
    (the map of :func:`step_range`, pass 2)."""
    c_, l_ = i // CH, i % CH
    x0, x1, x2 = F[c_, l_ + 0 * CH], F[c_, l_ + 1 * CH], F[c_, l_ + 2 * CH]
    x3, x4 = F[c_, l_ + 3 * CH], F[c_, l_ + 4 * CH]
    OUT[O_DYS, i] = x3 + CF[C_DS] * x2
    OUT[O_DYT, i] = x3 - CF[C_DTAIL] * x2
    OUT[O_DYCG, i], OUT[O_DPSI, i], OUT[O_R, i], OUT[O_BETA, i] = x3, x2, x1, x0
    pa = l_ + (F_P + P_AY) * CH
    OUT[O_AY, i] = F[c_, pa] * x0 + F[c_, pa + CH] * x1 + F[c_, pa + 2 * CH] * x4
    OUT[O_DELTAF, i] = x4


@njit(cache=True, _nrt=False)
def first(i, F, I, U, CF, CI, R, OBS, OUT):
    """Outputs at reset (``C x0``), first measurement and observation of env ``i``."""
    c_, l_ = i // CH, i % CH
    _outputs_at(i, F, CF, CI, OUT)
    OUT[O_DELTA, i] = OUT[O_CMD, i] = OUT[O_T, i] = 0.0
    OUT[O_MU, i], OUT[O_RHO, i] = F[c_, l_ + F_MU * CH], F[c_, l_ + F_RHO * CH]
    OUT[O_V, i] = F[c_, l_ + F_V * CH]
    OUT[O_REW, i] = 0.0
    rows = O_MEAS + CI[K_M]
    OUT[rows, i] = OUT[rows + 1, i] = 0.0  # not terminated, not truncated
    _measure(i, I, U, CF, CI, OUT)
    _ring_reset(i, R, OUT, CF, CI)
    _obs_rows(i, R, OBS, CI)
    I[c_, l_ + I_PEND * CH] = 0


@njit(cache=True, _nrt=False)
def _reset_env(i, F, I, U, P, CF, CI, H, R, OBS, OUT, W):
    """Autoreset of env ``i`` (a new episode and its first outputs); 1 if its matrix is new."""
    sample_into(i, F, I, U, CF, CI, W)
    if not begin(i, F, I, P, H, CF, CI):
        return 1
    first(i, F, I, U, CF, CI, R, OBS, OUT)
    return 0


#: Scratch of :func:`step_range`: ``WF`` holds the chunk's terminations and truncations,
#: then from ``_SC`` its output rows (at compile-time distances: vectorizable).
_SC = 2 * CH
#: Envs of a chunk below which a copy runs env by env (the single env: N = 1), not as a
#: loop over envs per row (each loop has a set-up cost).
_FEW = 8


@njit(cache=True, _nrt=False, nogil=True, error_model="numpy")
def step_range(lo, hi, mode, work, F, I, T, CF, CI, R, OBS, OUT):
    """Advance the envs of the chunks ``lo <= c < hi`` one step; returns the number of
    matrix misses, or -1 (and changes nothing) if an action of the batch (any chunk) is
    not finite.

    Each chunk of :data:`CH` envs runs as passes over its envs; the passes marked
    (vector) are loops over contiguous columns that LLVM vectorizes:

    1. autoreset: the envs that ended at the previous step (``mode`` :data:`MODE_NEXT_STEP`)
       are noted and their streams saved; they run through the passes (on the finished
       episode's state) and are reset at the end, their streams restored first;
    2. (vector) limits of the command, the ZOH step on the env's copy of its step record
       (the state rows of ``step_matrix``, structural zeros skipped: :func:`pack_step`),
       the outputs ``y = C x``;
    3. the events of the next hold interval (a call only when one is due or v ramps);
    4. (vector) the reward (module docstring of :mod:`lanekeep_env.reward`), the info
       scalars, termination (lane departure at ``d_lane`` ahead of the CG) and truncation;
    5. (vector) the noise draws of the M measured signals, then the measurements;
    6. the observations: the older lags copied from the env's last observation (its
       ring row, shifted by one lag), the normalized measurements and command of lag 0
       (vector), then the ring row updated (a contiguous copy);
    7. the outputs of the chunk (a scratch block that stays in the L1 cache) into ``OUT``
       (terminations and truncations as rows of it, 1.0 or 0.0).

    Every value is the expression of the scalar step it replaced, in the same order
    (no reassociation, no FMA contraction: numba's default), so results are unchanged.
    ``work`` is the thread's index: its scratch ``WF`` (float64) and ``WI`` (int64) of
    :func:`work_sizes` entries are at the end of ``CF`` and ``CI`` (:data:`K_WF`,
    :data:`K_WI`; no more array arguments: each costs the single env's call). Releases the
    GIL, so that disjoint ranges of chunks may run in parallel threads.
    """
    n = OUT.shape[1]
    rate, dmax, dt = CF[C_RATE], CF[C_DMAX], CF[C_DT]
    dlane, margin, ds, dtail = CF[C_DLANE], CF[C_MARGIN], CF[C_DS], CF[C_DTAIL]
    wdy, wacc, wjerk, wrate = CF[C_WDY], CF[C_WACC], CF[C_WJERK], CF[C_WRATE]
    idy, iacc, ijerk, irate = CF[C_IDY], CF[C_IACC], CF[C_IJERK], CF[C_IRATE]
    steps, M = CI[K_STEPS], CI[K_M]
    S, Hu, dinv = CI[K_S], CI[K_HU], CF[C_DINV]
    rows = O_MEAS + M
    bad = 0  # the actions of all envs (each thread checks all: none steps if one is bad)
    for j in range(n):
        a = OUT[rows + 2, np.uint64(j)]
        bad |= np.int64(not (abs(a) <= _FMAX))  # NaN or infinite
    if bad:
        return -1
    nqb, nz, std, src = CI[K_NQB], CI[K_NOISE], CI[K_STD], CI[K_SRC]
    off, inv, sig = CI[K_OBSOFF], CI[K_OBSINV], CI[K_OBSSIG]
    n_raw = (M + 3) // 4  # new raw draws of a step, at most
    # scratch (offsets as compile-time constants where a vectorized loop reads them):
    # WF the chunk's terminations and truncations, its outputs (from _SC), the scratch of
    # sample_into; WI the quarters left in buf at the step's first draw, the new raw draws
    # of the step, the autoresets, the raw draw in buf (3 CH), the last raw draw used
    # (4 CH), the new raw draws (7 CH), the saved streams of the autoresets (o_saved);
    # uint64 values are held in WI as int64 of the same bits
    U = I.view(np.uint64)  # the streams' columns of I
    P, H = _table_views(T)
    wf, nwf = CI[K_WF] + work * CI[K_NWF], CI[K_NWF]  # this thread's scratch in CF, CI
    wi, nwi = CI[K_WI] + work * CI[K_NWI], CI[K_NWI]
    WF, WI = CF[wf : wf + nwf], CI[wi : wi + nwi]  # views: indices >= 0, no wraparound
    n_rs = max(n_raw, 2)  # slots of new raw draws (the first two are always drawn)
    o_saved = (7 + n_rs) * CH
    ny, dim = CI[K_NY], CI[K_DIM]
    nmiss = 0
    for ch in range(lo, hi):
        b = ch * CH
        cnt = min(CH, n - b)
        # the chunk's columns are F[ch, column * CH + lane], its envs' actions and outputs
        # A[ub + lane] (unsigned): indices that numba does not wrap around (negative
        # indices), affine in the lane, at compile-time distances: vectorizable
        ub = np.uint64(b)
        # 1. autoreset: note the envs and save their streams
        nredo = 0
        if mode == MODE_NEXT_STEP:
            for lane in range(cnt):
                if I[ch, I_DONE * CH + lane] != 0:
                    WI[2 * CH + nredo] = lane
                    WI[o_saved + 0 * CH + nredo] = np.int64(U[ch, U_SHI * CH + lane])
                    WI[o_saved + 1 * CH + nredo] = np.int64(U[ch, U_SLO * CH + lane])
                    WI[o_saved + 2 * CH + nredo] = np.int64(U[ch, U_BUF * CH + lane])
                    WI[o_saved + 3 * CH + nredo] = I[ch, I_Q * CH + lane]
                    WI[o_saved + 4 * CH + nredo] = I[ch, I_NLEFT * CH + lane]
                    nredo += 1
        # 2. (vector) limits, ZOH step, outputs
        for lane in range(cnt):
            a = OUT[rows + 2, ub + np.uint64(lane)]
            a = 1.0 if a > 1.0 else (-1.0 if a < -1.0 else a)
            cmd = a * dmax
            f = lane
            prev = F[ch, f + F_DELTA * CH]
            d = cmd - prev
            delta = cmd if -rate <= d <= rate else prev + math.copysign(rate, d)
            rho0 = F[ch, f + F_RHO * CH]
            b0, b1, b2, b3 = F[ch, f], F[ch, f + CH], F[ch, f + 2 * CH], F[ch, f + 3 * CH]
            b4, b5, b6 = F[ch, f + 4 * CH], F[ch, f + 5 * CH], F[ch, f + 6 * CH]
            p = f + F_P * CH
            x0 = (
                F[ch, p] * b0 + F[ch, p + CH] * b1 + F[ch, p + 2 * CH] * b4 + F[ch, p + 3 * CH] * b5
            )
            x0 = x0 + F[ch, p + 4 * CH] * b6
            x0 = x0 + F[ch, p + 5 * CH] * delta
            x1 = F[ch, p + 6 * CH] * b0 + F[ch, p + 7 * CH] * b1 + F[ch, p + 8 * CH] * b4
            x1 = x1 + F[ch, p + 9 * CH] * b5 + F[ch, p + 10 * CH] * b6
            x1 = x1 + F[ch, p + 11 * CH] * delta
            x2 = F[ch, p + 12 * CH] * b0 + F[ch, p + 13 * CH] * b1 + F[ch, p + 14 * CH] * b2
            x2 = x2 + F[ch, p + 15 * CH] * b4 + F[ch, p + 16 * CH] * b5
            x2 = (
                x2
                + F[ch, p + 17 * CH] * b6
                + F[ch, p + 18 * CH] * delta
                + F[ch, p + 19 * CH] * rho0
            )
            x3 = F[ch, p + 20 * CH] * b0 + F[ch, p + 21 * CH] * b1 + F[ch, p + 22 * CH] * b2
            x3 = x3 + F[ch, p + 23 * CH] * b3 + F[ch, p + 24 * CH] * b4
            x3 = x3 + F[ch, p + 25 * CH] * b5 + F[ch, p + 26 * CH] * b6 + F[ch, p + 27 * CH] * delta
            x3 = x3 + F[ch, p + 28 * CH] * rho0
            x4 = F[ch, p + 29 * CH] * b4 + F[ch, p + 30 * CH] * b5 + F[ch, p + 31 * CH] * b6
            x4 = x4 + F[ch, p + 32 * CH] * delta
            x5 = F[ch, p + 33 * CH] * b4 + F[ch, p + 34 * CH] * b5 + F[ch, p + 35 * CH] * b6
            x5 = x5 + F[ch, p + 36 * CH] * delta
            x6 = F[ch, p + 37 * CH] * b4 + F[ch, p + 38 * CH] * b5 + F[ch, p + 39 * CH] * b6
            x6 = x6 + F[ch, p + 40 * CH] * delta
            F[ch, f], F[ch, f + CH], F[ch, f + 2 * CH], F[ch, f + 3 * CH] = x0, x1, x2, x3
            F[ch, f + 4 * CH], F[ch, f + 5 * CH], F[ch, f + 6 * CH] = x4, x5, x6
            WF[_SC + O_DYS * CH + lane] = x3 + ds * x2
            WF[_SC + O_DYT * CH + lane] = x3 - dtail * x2
            WF[_SC + O_DYCG * CH + lane], WF[_SC + O_DPSI * CH + lane] = x3, x2
            WF[_SC + O_R * CH + lane], WF[_SC + O_BETA * CH + lane] = x1, x0
            pa = p + P_AY * CH
            WF[_SC + O_AY * CH + lane] = (
                F[ch, pa] * x0 + F[ch, pa + CH] * x1 + F[ch, pa + 2 * CH] * x4
            )
            WF[_SC + O_DELTAF * CH + lane] = x4
            WF[_SC + O_DELTA * CH + lane], WF[_SC + O_CMD * CH + lane] = delta, cmd
        # 3. events of the next hold interval (a call only when one is due or v ramps)
        for lane in range(cnt):
            k = I[ch, I_K * CH + lane] + 1
            I[ch, I_K * CH + lane] = k
            if mode == MODE_NEXT_STEP and I[ch, I_DONE * CH + lane] != 0:
                continue  # reset below
            if k >= I[ch, I_NEXT * CH + lane] or F[ch, F_ACCEL * CH + lane] != 0.0:
                i = b + lane
                if _advance(i, k, F, I, CF, CI):
                    if not _lookup(i, F, I, P, H, CI):
                        I[ch, I_PEND * CH + lane] = PEND_MATRIX
                        nmiss += 1
        # 4. (vector) reward, info scalars, end of the episode
        for lane in range(cnt):
            f = lane
            dy_s, ay_s = WF[_SC + O_DYS * CH + lane], WF[_SC + O_AY * CH + lane]
            delta, cmd = WF[_SC + O_DELTA * CH + lane], WF[_SC + O_CMD * CH + lane]
            v, rho = F[ch, f + F_V * CH], F[ch, f + F_RHO * CH]
            ra = dy_s * idy
            rb = (ay_s - v * v * rho) * iacc
            rc = ((ay_s - F[ch, f + F_AY * CH]) / dt) * ijerk
            rd = ((delta - F[ch, f + F_DELTA * CH]) / dt) * irate
            cost = wdy * ra * ra + wacc * rb * rb + wjerk * rc * rc
            cost = cost + wrate * rd * rd
            WF[_SC + O_REW * CH + lane] = 1.0 / (1.0 + cost)
            F[ch, f + F_AY * CH], F[ch, f + F_CMD * CH], F[ch, f + F_DELTA * CH] = ay_s, cmd, delta
            k = I[ch, I_K * CH + lane]
            WF[_SC + O_MU * CH + lane], WF[_SC + O_RHO * CH + lane] = (
                F[ch, f + F_MU * CH],
                rho,
            )
            WF[_SC + O_V * CH + lane], WF[_SC + O_T * CH + lane] = v, k * dt
            x2, x3 = WF[_SC + O_DPSI * CH + lane], WF[_SC + O_DYCG * CH + lane]
            term = abs(x3 + dlane * x2) > margin
            trunc = k >= steps
            WF[lane] = 1.0 if term else 0.0
            WF[CH + lane] = 1.0 if trunc else 0.0
            I[ch, I_DONE * CH + lane] = 1 if (term or trunc) else 0
        # 5. (vector) the M noise table indices of this step: the 16-bit quarters that
        # _draw16 takes one by one (the rest of the raw draw in buf, then new raw draws,
        # lowest quarter first). WI: quarters left in buf (0), new raw draws (CH), buf
        # (3 CH), the last raw draw used (4 CH), the new raw draws (7 CH + t CH).
        for lane in range(cnt):
            q, nl = I[ch, I_Q * CH + lane], I[ch, I_NLEFT * CH + lane]
            if q == nqb:  # block used up: the next starts at a fresh raw draw
                q = 0
                nl = 0
            I[ch, I_Q * CH + lane] = q + M
            nw = (M - nl + 3) >> 2 if M > nl else 0
            WI[lane], WI[CH + lane] = nl, nw
            last = U[ch, U_BUF * CH + lane] if nl > 0 else _ZERO
            WI[3 * CH + lane] = np.int64(last)
            sh, sl = U[ch, U_SHI * CH + lane], U[ch, U_SLO * CH + lane]
            ih, il = U[ch, U_IHI * CH + lane], U[ch, U_ILO * CH + lane]
            # the first two new raw draws (a raw draw not needed is not read)
            raw1 = raw2 = _ZERO
            if nw >= 1:
                sh, sl, raw1 = _pcg_next(sh, sl, ih, il)
                last = raw1
                if nw >= 2:
                    sh, sl, raw2 = _pcg_next(sh, sl, ih, il)
                    last = raw2
            WI[7 * CH + lane], WI[8 * CH + lane] = np.int64(raw1), np.int64(raw2)
            U[ch, U_SHI * CH + lane], U[ch, U_SLO * CH + lane] = sh, sl
            WI[4 * CH + lane] = np.int64(last)
        for t in range(2, n_raw):  # more than 8 measured signals
            rt = (7 + t) * CH
            for lane in range(cnt):
                if WI[CH + lane] > t:
                    ih, il = U[ch, U_IHI * CH + lane], U[ch, U_ILO * CH + lane]
                    sh, sl = U[ch, U_SHI * CH + lane], U[ch, U_SLO * CH + lane]
                    sh, sl, raw = _pcg_next(sh, sl, ih, il)
                    U[ch, U_SHI * CH + lane], U[ch, U_SLO * CH + lane] = sh, sl
                    WI[rt + lane] = np.int64(raw)
                    WI[4 * CH + lane] = np.int64(raw)
        if cnt < _FEW:  # env by env
            for lane in range(cnt):
                nl = WI[lane]
                for j in range(M):
                    e = j - nl
                    if e < 0:
                        w = np.uint64(WI[3 * CH + lane]) >> np.uint64(16 * j)
                    else:
                        w = np.uint64(WI[(7 + (e >> 2)) * CH + lane]) >> np.uint64(16 * (e & 3))
                    WF[_SC + (O_MEAS + j) * CH + lane] = np.float64(w & _M16)
        else:
            for j in range(M):
                mj = _SC + (O_MEAS + j) * CH
                if j < 8:  # from buf (j < 4) or the first two new raw draws
                    sj = np.uint64(16 * j if j < 4 else 0)
                    for lane in range(cnt):
                        e = j - WI[lane]
                        raw = np.uint64(WI[7 * CH + lane] if e < 4 else WI[8 * CH + lane])
                        w = (
                            np.uint64(WI[3 * CH + lane]) >> sj
                            if e < 0
                            else raw >> np.uint64(16 * (e & 3))
                        )
                        WF[mj + lane] = np.float64(w & _M16)
                else:
                    for t in range((j - 4) // 4, j // 4 + 1):  # the new raw draw t
                        rt = (7 + t) * CH
                        for lane in range(cnt):
                            e = j - WI[lane]
                            if (e >> 2) == t:
                                w = np.uint64(WI[rt + lane]) >> np.uint64(16 * (e & 3))
                                WF[mj + lane] = np.float64(w & _M16)
        for lane in range(cnt):  # the unused quarters of the last raw draw
            nl, nw = WI[lane], WI[CH + lane]
            used = M if nw == 0 else (M - nl) - 4 * (nw - 1)
            w = np.uint64(WI[4 * CH + lane])
            if used > 0:  # buf >> 16 for each used quarter
                w = (w >> np.uint64(16 * (used - 1))) >> _S16
            U[ch, U_BUF * CH + lane] = w
            I[ch, I_NLEFT * CH + lane] = (nl - M) if nw == 0 else 4 - used
        if cnt >= _FEW:  # the measurements: source plus noise
            for j in range(M):
                mj, sj, sd = _SC + (O_MEAS + j) * CH, _SC + CI[src + j] * CH, CF[std + j]
                for lane in range(cnt):
                    nzi = nz + (np.int64(WF[mj + lane]) >> NOISE_SHIFT)
                    WF[mj + lane] = WF[sj + lane] + CF[nzi] * sd
        else:
            for lane in range(cnt):
                for j in range(M):
                    mj = _SC + (O_MEAS + j) * CH + lane
                    nzi = nz + (np.int64(WF[mj]) >> NOISE_SHIFT)
                    WF[mj] = WF[_SC + CI[src + j] * CH + lane] + CF[nzi] * CF[std + j]
        # 6. the observations: the last one shifted by a lag (from the ring row), lag 0
        # (vector: the normalized measurements and command), the ring row updated
        if cnt < _FEW:  # env by env
            for lane in range(cnt):
                i = b + lane
                e = np.uint64(i)
                _copy8(OBS, e, S, R, 0, ny - S)
                if Hu > 1:
                    _copy8(OBS, e, ny + 1, R, ny, Hu - 1)
                for s in range(S):
                    ms = _SC + (O_MEAS + CI[sig + s]) * CH + lane
                    OBS[i, s] = np.float32((WF[ms] - CF[off + s]) * CF[inv + s])
                if Hu > 0:
                    OBS[i, ny] = np.float32(WF[_SC + O_CMD * CH + lane] * dinv)
                _copy8(R, e, 0, OBS, 0, dim)
        else:
            for lane in range(cnt):  # the older lags: the last observation shifted
                e = ub + np.uint64(lane)
                _copy8(OBS, e, S, R, 0, ny - S)
                if Hu > 1:
                    _copy8(OBS, e, ny + 1, R, ny, Hu - 1)
            for s in range(S):
                ms, o_s, i_s = (O_MEAS + CI[sig + s]) * CH, CF[off + s], CF[inv + s]
                us = np.uint64(s)
                for lane in range(cnt):
                    OBS[ub + np.uint64(lane), us] = np.float32((WF[_SC + ms + lane] - o_s) * i_s)
            if Hu > 0:
                uny = np.uint64(ny)
                for lane in range(cnt):
                    OBS[ub + np.uint64(lane), uny] = np.float32(WF[_SC + O_CMD * CH + lane] * dinv)
            for lane in range(cnt):  # the ring row: this observation
                e = ub + np.uint64(lane)
                _copy8(R, e, 0, OBS, 0, dim)
        # 7. the chunk's outputs (row by row, vectorized; env by env for a few envs,
        # where the set-up of a loop per row costs more than the copy)
        if cnt >= _FEW:
            for r in range(rows):
                for lane in range(cnt):
                    OUT[r, ub + np.uint64(lane)] = WF[_SC + r * CH + lane]
        else:
            for lane in range(cnt):
                for r in range(rows):
                    OUT[r, b + lane] = WF[_SC + r * CH + lane]
        for lane in range(cnt):
            OUT[rows, ub + np.uint64(lane)] = WF[lane]
            OUT[rows + 1, ub + np.uint64(lane)] = WF[CH + lane]
        # 1. (end) the resets, on the streams as they were before this step
        for j in range(nredo):
            lane = WI[2 * CH + j]
            U[ch, U_SHI * CH + lane] = np.uint64(WI[o_saved + 0 * CH + j])
            U[ch, U_SLO * CH + lane] = np.uint64(WI[o_saved + 1 * CH + j])
            U[ch, U_BUF * CH + lane] = np.uint64(WI[o_saved + 2 * CH + j])
            I[ch, I_Q * CH + lane] = WI[o_saved + 3 * CH + j]
            I[ch, I_NLEFT * CH + lane] = WI[o_saved + 4 * CH + j]
            ws = WF[(rows + 2) * CH :]
            nmiss += _reset_env(b + lane, F, I, U, P, CF, CI, H, R, OBS, OUT, ws)
    return nmiss


@njit(cache=True, _nrt=False)
def _sample_rows(idx, F, I, U, CF, CI, W):
    for i in idx:
        sample_into(i, F, I, U, CF, CI, W)


@njit(cache=True, _nrt=False)
def _begin_rows(idx, F, I, P, H, CF, CI):
    nmiss = 0
    for i in idx:
        if not begin(i, F, I, P, H, CF, CI):
            nmiss += 1
    return nmiss


@njit(cache=True, _nrt=False)
def _first_rows(idx, F, I, U, CF, CI, R, OBS, OUT):
    for i in idx:
        first(i, F, I, U, CF, CI, R, OBS, OUT)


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
        steps=sc.episode_steps,
        nqb=rows * M,
        nraw=(rows * M + 3) // 4,
        nunif=sc.n_uniforms,
        max_curve=sc.max_curve_events,
        mu_lo=sc.mu_steps[0],
        mu_hi=sc.mu_steps[1],
        curve_lo=sc.curve_steps[0],
        curve_hi=sc.curve_steps[1],
        accel_steps=max(round(sc.accel_duration / sc.dt), 1),
        mu_with_curve=int(sc.mu_step_with_curve),
        nroads=len(sc.roads),
        S=S,
        H=H,
        Hu=Hu,
        ny=S * (H + 1),
        dim=S * (H + 1) + Hu,
        wr=sc.max_curve_events + 1,
        wm=sc.mu_steps[1] + 2,
        M=M,
    )
    ci.update(nr=-(-(S * (H + 1) + Hu) // 16) * 16)  # rows of 64 bytes
    ci.update(ncf=FE + ci["wr"] + ci["wm"], nci=NI + ci["wr"] + ci["wm"])
    tail = {
        "at_roads": [ROAD_TYPES.index(r) for r in sc.roads],
        "at_src": [_O_INFO[s.source] for s in table],
        "at_obs_sig": [names.index(s.name) for s in obs],
        "at_jump": _jump_table(ci["nraw"]),
    }
    ci_list = [ci[k] for k in CI_LAYOUT]
    for key, vals in tail.items():
        ci_list[CI_LAYOUT.index(key)] = len(ci_list)
        ci_list += vals
    return (
        np.concatenate([np.array(cf), NOISE_QUANTILES]),
        np.array(ci_list, dtype=np.int64),
        names,
    )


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


def work_sizes(ci: np.ndarray, out_rows: int) -> tuple[int, int]:
    """Sizes of the float64 and int64 scratch of :func:`step_range` (and, the float part
    after ``(out_rows + 2) CH``, of :func:`sample_into`)."""
    n_rs = max((int(ci[K_M]) + 3) // 4, 2)
    sample = int(ci[K_NUNIF]) + max(int(ci[K_MCURVE]), 2) + 1
    return (out_rows + 2) * CH + sample, (12 + n_rs) * CH


def _at(i: int, ncol: int) -> int:
    """Flat index of column 0 of env ``i`` in a per-env array of ``ncol`` columns (by chunks
    of :data:`CH` envs, column-major within a chunk)."""
    return (i // CH) * ncol * CH + i % CH


class _MatrixTable:
    """The distinct step records (:func:`pack_step`) ``P``, hashed by (v, mu, bw) in ``H``
    (rows ``(v, mu, bw, index)``, open addressing, NaN v: empty)."""

    _LIMIT = 65536  # entries; beyond, the table is rebuilt from the keys in use

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self._alloc(64)

    def _alloc(self, cap: int) -> None:
        #: One array for the kernel's call (each array argument costs the single env's
        #: step): the hash rows, then the records; ``H`` and ``P`` are views of it.
        self.T = np.zeros(cap * (16 + NP))
        self.H = self.T[: 16 * cap].reshape(4 * cap, 4)
        self.H[:] = np.nan
        self.P = self.T[16 * cap :].reshape(cap, NP)
        self.keys = np.zeros((cap, 3))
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
        self.P[j] = pack_step(
            step_matrix(v, mu, bw, sc.dt, sc.d_s, sc.d_t),
            output_matrix(v, mu, bw, sc.d_s, sc.d_t),
            sc.d_s,
            sc.d_t,
        )
        self.keys[j] = (v, mu, bw)
        _insert(self.H, v, mu, bw, j)
        self.count = j + 1
        return j

    def fill(self, batch: Batch, rows: np.ndarray) -> None:
        """Set the matrix index of ``rows`` (after a miss) and copy their records into the
        envs' columns, pruning an oversized table (the other envs keep their records, only
        their indices change)."""
        keys, mat = batch.column("f", (F_V, F_MU, F_BW)), batch.column("i", (I_MAT,))[0]
        if self.count + len(rows) > self._LIMIT:
            live = np.setdiff1d(np.arange(batch.n), rows)
            self._alloc(64)
            for k in {tuple(k) for k in keys[:, live].T.tolist()}:
                self.index(*k)
            for i in live.tolist():
                mat[i] = self.index(*keys[:, i])
        for i in rows.tolist():
            mat[i] = self.index(*keys[:, i])
        batch.set_column("i", I_MAT, mat)
        _load_records(rows, batch.f, batch.i, self.P, batch.ci)


class Batch:
    """State and compiled step of ``n`` lane-keeping envs of one scenario.

    The per-env arrays are flat, by chunks of :data:`CH` envs and column-major within a
    chunk (:func:`_at`; :meth:`column` reads a column of all envs): :attr:`f` (float64)
    has the columns :data:`F_LAYOUT`, the env's copy of its step record (:data:`NPR`
    columns from :data:`F_P`), then the values of its curvature and mu events (``wr`` and
    ``wm`` columns from :data:`FE`); :attr:`i` (int64) :data:`I_LAYOUT`, then the steps of
    those events (padded with :data:`NEVER`); :attr:`rng` (uint64) :data:`U_LAYOUT`;
    :attr:`ring` (float32) has one row per env (padded to whole chunks and to 64 bytes):
    its last observation (the layout of
    :class:`~lanekeep_env.observation.ObservationBuilder`, lags newest first), from which
    the next step copies the older lags, one lag further on.

    Parameters
    ----------
    scenario : Scenario
    n : int
        Number of envs.
    parallel_from : int
        From this batch size on, the chunks are split into ``threads`` ranges stepped in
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
        #: Rows of the outputs: :data:`INFO`, the reward, the measurements.
        self.out_rows = O_MEAS + len(self.measured)
        #: Row of the actions in the output block (after terminations and truncations).
        self.act_row = self.out_rows + 2
        self.dim = int(self.ci[K_DIM])
        self.nch = nch = chunks(n)
        ncf, nci = int(self.ci[K_NCF]), int(self.ci[K_NCI])
        self.f = np.zeros((nch, ncf * CH))
        self.i = np.zeros((nch, nci * CH), dtype=np.int64)
        #: The streams: :attr:`i` as uint64 (columns :data:`U_LAYOUT` from ``U_SHI``).
        self.rng = self.i.view(np.uint64)
        self._view("i")[:, NI:] = NEVER
        self._view("i")[:, I_Q] = self.ci[K_NQB]  # no block yet: nothing to skip at first reset
        self.ring = np.zeros((nch * CH, int(self.ci[K_NR])), dtype=np.float32)
        self.table = _MatrixTable(sc)
        t = threads if threads is not None else len(os.sched_getaffinity(0))
        self.threads = max(1, min(int(t), n // 256 or 1, nch)) if n >= parallel_from else 1
        self._pool: ThreadPoolExecutor | None = None
        nf, ni = work_sizes(self.ci, self.out_rows)  # the threads' scratch, after CF and CI
        self.ci[[K_WF, K_NWF, K_WI, K_NWI]] = len(self.cf), nf, len(self.ci), ni
        self.cf = np.concatenate([self.cf, np.zeros(self.threads * nf)])
        self.ci = np.concatenate([self.ci, np.zeros(self.threads * ni, dtype=np.int64)])
        wf = int(self.ci[K_WF])
        self._ws = self.cf[wf + (self.out_rows + 2) * CH : wf + nf]  # sample_into's scratch
        self._step1 = None  # step_one's compiled step_range and the tables it saw
        self._step1_T: np.ndarray | None = None

    # ------------------------------------------------------------------ columns
    def _ncol(self, name: str) -> int:
        return int(self.ci[K_NCF] if name == "f" else self.ci[K_NCI])

    def _view(self, name: str) -> np.ndarray:
        """The flat array ``name`` as (chunk, column, env in chunk): a view."""
        return getattr(self, name).reshape(self.nch, self._ncol(name), CH)

    def column(self, name: str, cols: Sequence[int]) -> np.ndarray:
        """Columns ``cols`` of the array ``name`` ("f", "i" or "rng") of all envs, a copy
        (len(cols), n)."""
        v = self._view(name)[:, list(cols), :]
        return v.transpose(1, 0, 2).reshape(len(cols), -1)[:, : self.n].copy()

    def set_column(self, name: str, col: int, values: np.ndarray) -> None:
        """Write column ``col`` of the array ``name`` for all envs."""
        flat = self._view(name)[:, col, :].reshape(-1)
        flat[: self.n] = values
        self._view(name)[:, col, :] = flat.reshape(self.nch, CH)

    def _env(self, name: str, i: int) -> tuple[np.ndarray, np.ndarray]:
        """The array ``name`` flat and the indices of env ``i``'s columns in it."""
        ncol = self._ncol(name)
        return getattr(self, name).reshape(-1), _at(i, ncol) + CH * np.arange(ncol)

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
        u, ui = self._env("rng", i)
        u[ui[[U_SHI, U_SLO, U_IHI, U_ILO]]] = (s >> 64, s & m, inc >> 64, inc & m)
        it, ii = self._env("i", i)
        it[ii[I_Q]] = self.ci[K_NQB]
        it[ii[I_NLEFT]] = 0

    def store_state(self, i: int, gen: np.random.Generator) -> None:
        """Write env ``i``'s stream position back into a numpy PCG64 generator."""
        bg = gen.bit_generator
        st = bg.state
        u, ui = self._env("rng", i)
        r = [int(x) for x in u[ui[[U_SHI, U_SLO, U_IHI, U_ILO]]]]
        st["state"] = {"state": (r[0] << 64) | r[1], "inc": (r[2] << 64) | r[3]}
        bg.state = st

    # ------------------------------------------------------------------ episodes
    def episode(self, i: int) -> Episode:
        """Env ``i``'s current episode as an :class:`Episode`."""
        c, lane = divmod(i, CH)
        f, it = self.f[c, lane::CH].tolist(), self.i[c, lane::CH].tolist()
        wr, wm = int(self.ci[K_WR]), int(self.ci[K_WM])
        t, x = it[NI : NI + wr + wm], f[FE : FE + wr + wm]
        rho = tuple((k, v) for k, v in zip(t[:wr], x[:wr], strict=True) if k != NEVER)
        mu = tuple((k, v) for k, v in zip(t[wr:], x[wr:], strict=True) if k != NEVER)
        return Episode(
            v0=f[F_V0],
            accel=f[F_ACCEL],
            accel_start=it[I_ASTART],
            accel_end=it[I_AEND],
            bandwidth_hz=f[F_BW],
            mu0=f[F_MU0],
            dy0=f[F_DY0],
            rho_events=rho,
            mu_events=mu,
            road=ROAD_TYPES[it[I_ROAD]],
        )

    def set_episode(self, i: int, ep: Episode) -> None:
        """Write an episode (e.g. changed by reset options) into env ``i``'s tables."""
        wr, wm = int(self.ci[K_WR]), int(self.ci[K_WM])
        if len(ep.rho_events) + 1 > wr or len(ep.mu_events) + 1 > wm:
            self._widen(max(wr, len(ep.rho_events) + 1), max(wm, len(ep.mu_events) + 1))
            wr, wm = int(self.ci[K_WR]), int(self.ci[K_WM])
        (f, fi), (it, ii) = self._env("f", i), self._env("i", i)
        f[fi[[F_V0, F_MU0, F_BW, F_ACCEL, F_DY0]]] = (
            ep.v0,
            ep.mu0,
            ep.bandwidth_hz,
            ep.accel,
            ep.dy0,
        )
        it[ii[[I_ASTART, I_AEND, I_ROAD]]] = (
            ep.accel_start,
            ep.accel_end,
            ROAD_TYPES.index(ep.road),
        )
        it[ii[NI : NI + wr + wm]], f[fi[FE : FE + wr + wm]] = NEVER, 0.0
        for off, evs in ((0, ep.rho_events), (wr, ep.mu_events)):
            for j, (k, val) in enumerate(evs):
                it[ii[NI + off + j]], f[fi[FE + off + j]] = k, val

    def _widen(self, wr: int, wm: int) -> None:
        """Widen the event columns to ``wr`` curvature and ``wm`` mu events."""
        owr, owm = int(self.ci[K_WR]), int(self.ci[K_WM])
        f0, i0 = self._view("f"), self._view("i")
        f = np.zeros((self.nch, FE + wr + wm, CH))
        it = np.full((self.nch, NI + wr + wm, CH), NEVER, dtype=np.int64)
        f[:, :FE], it[:, :NI] = f0[:, :FE], i0[:, :NI]
        for new, old, w in ((0, 0, owr), (wr, owr, owm)):
            f[:, FE + new : FE + new + w] = f0[:, FE + old : FE + old + w]
            it[:, NI + new : NI + new + w] = i0[:, NI + old : NI + old + w]
        self.f, self.i = f.reshape(self.nch, -1), it.reshape(self.nch, -1)
        self.rng = self.i.view(np.uint64)
        self.ci[K_WR], self.ci[K_WM] = wr, wm
        self.ci[K_NCF], self.ci[K_NCI] = FE + wr + wm, NI + wr + wm

    # ------------------------------------------------------------------ reset / step
    def new_outputs(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh (uninitialized) observation and output blocks. The output block has
        :attr:`out_rows` rows of outputs, then the terminations and truncations (1.0 or
        0.0) and the actions (the step's input, :attr:`act_row`): one array for the
        kernel's call (each array argument costs the single env's step)."""
        n = self.n
        return np.empty((n, self.dim), dtype=np.float32), np.empty((self.out_rows + 3, n))

    def reset(self, idx: np.ndarray, options_fn=None, outputs=None):
        """Start new episodes in the envs ``idx`` (int64 array); returns the blocks ``(obs,
        out)``.

        ``options_fn(i, episode) -> episode`` may change the drawn episodes (reset options).
        ``outputs``: the ``(obs, out)`` blocks to write (default: fresh ones).
        """
        obs, out = outputs if outputs is not None else self.new_outputs()
        _sample_rows(idx, self.f, self.i, self.rng, self.cf, self.ci, self._ws)
        if options_fn is not None:
            for i in idx.tolist():
                self.set_episode(i, options_fn(i, self.episode(i)))
        t = self.table
        if _begin_rows(idx, self.f, self.i, t.P, t.H, self.cf, self.ci):
            pend = self.column("i", (I_PEND,))[0]
            t.fill(self, idx[pend[idx] != 0])
        _first_rows(idx, self.f, self.i, self.rng, self.cf, self.ci, self.ring, obs, out)
        return obs, out

    def done(self, out: np.ndarray) -> np.ndarray:
        """The terminations and truncations of an output block, bool (2, n)."""
        return out[self.out_rows : self.out_rows + 2] != 0.0

    def step(self, actions: np.ndarray, mode: int = MODE_NONE, outputs=None):
        """One step of all envs (``actions`` (n,) real numbers); returns the blocks ``(obs,
        out, done)`` (``done``: the terminations and truncations, bool (2, n)); ``mode``
        :data:`MODE_NEXT_STEP` resets the envs that ended at the previous step instead of
        stepping them (their action is ignored). A NaN or infinite action raises
        ``ValueError`` (checked in the kernel, before any env is stepped).

        ``outputs``: the ``(obs, out)`` blocks to write (default: fresh ones).
        """
        obs, out = outputs if outputs is not None else self.new_outputs()
        out[self.act_row] = actions
        t = self.table
        args = (self.f, self.i, t.T, self.cf, self.ci, self.ring, obs, out)
        if self.threads == 1:
            nmiss = step_range(0, self.nch, mode, 0, *args)
        else:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads - 1)
            cuts = np.linspace(0, self.nch, self.threads + 1).astype(int).tolist()
            futs = [
                self._pool.submit(step_range, cuts[j], cuts[j + 1], mode, j, *args)
                for j in range(1, self.threads)
            ]
            nmiss = step_range(0, cuts[1], mode, 0, *args)
            nmiss += sum(f.result() for f in futs)
        if nmiss:
            self._after_misses(obs, out, nmiss)
        return obs, out, self.done(out)

    def step_one(self, action: float, obs, out) -> None:
        """:meth:`step` of a batch of one env (the single env's step, its Python overhead cut
        to the one compiled call): ``action`` a finite float, the blocks written in place
        (``out[out_rows:out_rows + 2, 0]``: termination and truncation)."""
        t = self.table
        out[self.act_row, 0] = action
        args = (0, 1, MODE_NONE, 0, self.f, self.i, t.T, self.cf, self.ci, self.ring, obs, out)
        if self._step1 is None or t.T is not self._step1_T:
            nmiss = step_range(*args)  # compiles or loads the overload for these types
            # its compiled entry point, without the dispatcher's type resolution (a third
            # of the call's cost); the arrays keep their types: obs is always a fresh
            # (1, dim) float32 block, the others are this batch's own (those of the env,
            # reallocated when the event columns widen, C-contiguous 2-d like the first),
            # and the table's (reallocated when it grows) is checked by identity
            self._step1 = step_range.get_overload(tuple(numba.typeof(x) for x in args))
            self._step1_T = t.T
        else:
            nmiss = self._step1(*args)
        if nmiss:
            self._after_misses(obs, out, nmiss)

    def _after_misses(self, obs, out, nmiss: int) -> None:
        """Table the new matrices of this step; finish the resets that waited for one. A
        negative ``nmiss``: the kernel found a non-finite action and stepped no env."""
        if nmiss < 0:
            a = out[self.act_row]
            bad = np.flatnonzero(~np.isfinite(a)).tolist()
            raise ValueError(f"action must be finite, got {a[bad].tolist()} at env indices {bad}")
        t = self.table
        pend = self.column("i", (I_PEND,))[0]
        rows = np.flatnonzero(pend)
        t.fill(self, rows)
        firsts = rows[pend[rows] == PEND_FIRST]
        pend[rows] = 0
        self.set_column("i", I_PEND, pend)
        if len(firsts):
            _first_rows(firsts, self.f, self.i, self.rng, self.cf, self.ci, self.ring, obs, out)


def seeded_generators(seeds: Sequence[int | None]) -> list[np.random.Generator]:
    """gymnasium's ``seeding.np_random`` generators for the given seeds."""
    from gymnasium.utils import seeding

    return [seeding.np_random(None if s is None else int(s))[0] for s in seeds]
