"""Exact zero-order-hold discretization of :func:`lanekeep_env.plant.lateral_plant_ss`.

The env holds the commanded steering angle ``delta`` [rad] and the road curvature
``rho_ref`` [1/m] constant over each control period ``dt`` [s]; the speed ``v`` and the
adhesion ``mu`` are also constant within a step. For such piecewise-constant inputs the
discrete system

.. math:: x_{k+1} = \\Phi x_k + \\Gamma u_k, \\qquad
          \\begin{bmatrix}\\Phi & \\Gamma\\\\ 0 & I\\end{bmatrix}
          = \\exp\\left(\\begin{bmatrix}A & B\\\\ 0 & 0\\end{bmatrix} dt\\right)

is exact (no ODE solver). ``A, B, C`` come from
:func:`~lanekeep_env.plant.lateral_plant_matrices`, the matrices of
:func:`~lanekeep_env.plant.lateral_plant_ss`, the one source of truth shared with the
analysis. The plant has no feedthrough (D = 0), so
the outputs at the end of a step are ``y_{k+1} = C x_{k+1} = C Phi x_k + C Gamma u_k``;
:func:`step_matrix` stacks both maps into one matrix so that one (batched) product advances
the state and evaluates the outputs.

Matrices are cached in a bounded module-level :func:`functools.lru_cache`, keyed on values
rounded to 12 decimals, and computed on one BLAS thread (:mod:`lanekeep_env.blas`).
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg

from .blas import one_blas_thread
from .params import ActuatorParams, SensorGeometry, VehicleParams
from .plant import PLANT_OUTPUTS, PLANT_STATES, lateral_plant_matrices

__all__ = [
    "N_INPUTS",
    "N_STATES",
    "STEP_OUTPUTS",
    "discretize_zoh",
    "output_matrix",
    "step_matrix",
]

#: Outputs evaluated after each step (rows ``N_STATES:`` of :func:`step_matrix`).
STEP_OUTPUTS = ("dy_S", "dy_T", "dy_CG", "dpsi", "r", "beta", "ay_S", "delta_f")
#: Number of plant states (:data:`lanekeep_env.plant.PLANT_STATES`).
N_STATES = len(PLANT_STATES)
#: Plant inputs: ``delta`` [rad], ``rho_ref`` [1/m].
N_INPUTS = 2
_CACHE_SIZE = 32768
_STEP_ROWS = [PLANT_OUTPUTS.index(name) for name in STEP_OUTPUTS]


def discretize_zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization by the matrix exponential of the augmented matrix.

    Parameters
    ----------
    A : ndarray (n, n)
    B : ndarray (n, m)
    dt : float
        Hold period [s], > 0.

    Returns
    -------
    Phi : ndarray (n, n)
        ``exp(A dt)``.
    Gamma : ndarray (n, m)
        ``int_0^dt exp(A s) ds B``.
    """
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = B
    E = scipy.linalg.expm(aug * dt)
    return E[:n, :n], E[:n, n:]


@functools.lru_cache(maxsize=_CACHE_SIZE)
@one_blas_thread
def _step_matrix_cached(
    v: float, mu: float, bandwidth_hz: float, dt: float, d_s: float, d_t: float
) -> tuple[np.ndarray, np.ndarray]:
    A, B, C_all, D = lateral_plant_matrices(
        v,
        mu,
        VehicleParams.table1(),
        SensorGeometry(d_s=d_s, d_t=d_t),
        ActuatorParams(bandwidth_hz=bandwidth_hz),
    )
    if np.any(D != 0.0):  # the stacking below relies on D = 0
        raise RuntimeError("lateral_plant_ss has a feedthrough term; step_matrix assumes D = 0")
    Phi, Gamma = discretize_zoh(A, B, dt)
    C = C_all[_STEP_ROWS]
    G = np.vstack([np.hstack([Phi, Gamma]), C @ np.hstack([Phi, Gamma])])
    G.setflags(write=False)
    C.setflags(write=False)
    return G, C


def cache_key(x: float) -> float:
    """A parameter as the matrix cache keys it (and the matrices use it): 12 decimals."""
    return round(float(x), 12)


_key = cache_key


def step_matrix(
    v: float, mu: float, bandwidth_hz: float, dt: float, d_s: float = 1.96, d_t: float = 2.84
) -> np.ndarray:
    """One-step map of the sampled plant, ``[x_{k+1}; y_{k+1}] = G [x_k; u_k]``.

    Parameters
    ----------
    v : float
        Speed [m/s] held over the step.
    mu : float
        Road adhesion in [0.05, 1] (params.MU_RANGE).
    bandwidth_hz : float
        Actuator -3 dB bandwidth [Hz] (eq. 8).
    dt : float
        Control period [s].
    d_s, d_t : float
        Front / tail sensor positions ahead of / behind the CG [m].

    Returns
    -------
    ndarray (N_STATES + len(STEP_OUTPUTS), N_STATES + 2), read-only
        Columns: the states :data:`~lanekeep_env.plant.PLANT_STATES`, then ``delta`` [rad]
        and ``rho_ref`` [1/m]. Rows: the next state, then :data:`STEP_OUTPUTS` at the next
        sample.
    """
    return _step_matrix_cached(
        _key(v), _key(mu), _key(bandwidth_hz), _key(dt), _key(d_s), _key(d_t)
    )[0]


def output_matrix(
    v: float, mu: float, bandwidth_hz: float, d_s: float = 1.96, d_t: float = 2.84
) -> np.ndarray:
    """Output matrix ``C`` of :data:`STEP_OUTPUTS` over the plant states (D = 0), read-only."""
    return _step_matrix_cached(_key(v), _key(mu), _key(bandwidth_hz), 0.02, _key(d_s), _key(d_t))[1]
