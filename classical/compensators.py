"""Reusable compensator constructors of section 4.1: the higher-order lead L(phi) and the
PIDmTn structure.

PIDmTn (section 4.1): a proportional gain, an integral term that adds no phase lag near
cross-over, an m-th order lead (m zeros) and an n-th order low pass (n poles, n > m) for
roll-off, so that the compensator is strictly proper:

.. math::
    C(s) = K_P \\left(1 + \\frac{1}{T_I s}\\right)
           \\frac{\\prod_{i=1}^{m} (1 + s/z_i)}{\\prod_{j=1}^{n} (1 + s/p_j)}.

L(phi) is an m-section lead whose phase stays at or above ``phi`` over a band
[omega_lo, omega_hi] (the paper's L(50), Fig. 12): section i has zero z_i and pole
p_i = alpha z_i, the section centres sqrt(z_i p_i) are geometrically spaced over the band
and alpha is the smallest ratio that keeps the phase >= phi on the whole band. Closed form
of its phase (used by the tests):

.. math:: \\arg L(j\\omega) = \\sum_i \\arctan(\\omega/z_i) - \\arctan(\\omega/p_i).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.optimize import brentq

from lanekeep_env.params import check_positive

__all__ = ["Lead", "lead", "lead_phase_deg", "pidmtn"]


def _check_band(omega_lo: float, omega_hi: float) -> tuple[float, float]:
    lo = check_positive("omega_lo", omega_lo)
    hi = check_positive("omega_hi", omega_hi)
    if hi <= lo:
        raise ValueError(f"omega_hi must be > omega_lo [rad/s], got {hi!r} <= {lo!r}")
    return lo, hi


def _check_phase(phi_deg: float, sections: int) -> float:
    phi = float(phi_deg)
    if not math.isfinite(phi) or not 0.0 < phi < 90.0 * sections:
        raise ValueError(
            f"phi_deg must lie in (0, {90 * sections}) deg for {sections} section(s), got {phi!r}"
        )
    return phi


def _check_sections(sections: int) -> int:
    if isinstance(sections, bool) or int(sections) != sections or not 1 <= int(sections) <= 8:
        raise ValueError(f"sections must be an integer in 1..8, got {sections!r}")
    return int(sections)


def lead_phase_deg(omega: np.ndarray | float, zeros: Sequence[float], poles: Sequence[float]):
    """Closed-form phase [deg] of prod (1 + s/z_i) / prod (1 + s/p_j) at s = j omega."""
    w = np.asarray(omega, dtype=float)
    ph = sum(np.arctan(w / z) for z in zeros) - sum(np.arctan(w / p) for p in poles)
    return np.degrees(ph)


@dataclass(frozen=True)
class Lead:
    """An m-section lead L(phi): zeros, poles [rad/s], gain and the band it was built for.

    Attributes
    ----------
    phi_deg : float
        Required minimum phase lead over the band [deg].
    omega_lo, omega_hi : float
        The band [rad/s].
    zeros, poles : tuple of float
        Section corner frequencies [rad/s] (zeros z_i < poles p_i = alpha z_i).
    alpha : float
        Pole/zero ratio of every section.
    gain : float
        Static gain k so that |L(j sqrt(omega_lo omega_hi))| = 1 (unit gain at band centre).
    min_phase_deg, max_phase_deg : float
        Achieved phase extremes over the band [deg] (closed form).
    """

    phi_deg: float
    omega_lo: float
    omega_hi: float
    zeros: tuple[float, ...]
    poles: tuple[float, ...]
    alpha: float
    gain: float
    min_phase_deg: float
    max_phase_deg: float

    def tf(self) -> ct.TransferFunction:
        """L(s) = k prod (1 + s/z_i)/(1 + s/p_i) as a transfer function."""
        num = np.array([1.0])
        den = np.array([1.0])
        for z, p in zip(self.zeros, self.poles, strict=True):
            num = np.polymul(num, [1.0 / z, 1.0])
            den = np.polymul(den, [1.0 / p, 1.0])
        return ct.tf(self.gain * num, den)


def _lead_corners(alpha: float, lo: float, hi: float, m: int) -> tuple[list[float], list[float]]:
    if m == 1:
        centres = [math.sqrt(lo * hi)]
    else:
        centres = list(np.geomspace(lo, hi, m))
    zeros = [c / math.sqrt(alpha) for c in centres]
    poles = [c * math.sqrt(alpha) for c in centres]
    return zeros, poles


def lead(
    phi_deg: float, omega_lo: float, omega_hi: float, sections: int = 2, n_grid: int = 400
) -> Lead:
    """The higher-order lead L(phi) of section 4.1: phase >= ``phi_deg`` on the band.

    Parameters
    ----------
    phi_deg : float
        Minimum phase lead [deg] over [omega_lo, omega_hi] (the paper's L(50): 50).
    omega_lo, omega_hi : float
        The band of possible cross-over frequencies [rad/s].
    sections : int
        Number m of first-order lead sections (1..8).
    n_grid : int
        Frequencies (log spaced) on which the band minimum is evaluated.

    Returns
    -------
    Lead
        With the smallest pole/zero ratio alpha meeting the phase on the grid (found by
        Brent's method on the closed-form phase) and unit gain at the band centre.
    """
    m = _check_sections(sections)
    phi = _check_phase(phi_deg, m)
    lo, hi = _check_band(omega_lo, omega_hi)
    grid = np.geomspace(lo, hi, int(n_grid))

    def shortfall(log_alpha: float) -> float:
        z, p = _lead_corners(math.exp(log_alpha), lo, hi, m)
        return float(lead_phase_deg(grid, z, p).min()) - phi

    hi_log = 1.0
    while shortfall(hi_log) < 0.0:
        hi_log *= 2.0
        if hi_log > 60.0:  # pragma: no cover - phi < 90 m always reachable
            raise ValueError(f"phi_deg={phi} not reachable with {m} section(s) on this band")
    alpha = math.exp(brentq(shortfall, 1e-9, hi_log, xtol=1e-12))
    z, p = _lead_corners(alpha, lo, hi, m)
    wm = math.sqrt(lo * hi)
    mag = float(
        np.prod([abs((1 + 1j * wm / zi) / (1 + 1j * wm / pi)) for zi, pi in zip(z, p, strict=True)])
    )
    ph = lead_phase_deg(grid, z, p)
    return Lead(
        phi_deg=phi,
        omega_lo=lo,
        omega_hi=hi,
        zeros=tuple(z),
        poles=tuple(p),
        alpha=alpha,
        gain=1.0 / mag,
        min_phase_deg=float(ph.min()),
        max_phase_deg=float(ph.max()),
    )


def pidmtn(
    kp: float,
    ti: float | None,
    zeros: Sequence[float],
    poles: Sequence[float],
) -> ct.TransferFunction:
    """The PIDmTn compensator of section 4.1 (see the module docstring).

    Parameters
    ----------
    kp : float
        Proportional gain K_P > 0 [rad/m for displacement feedback].
    ti : float or None
        Integral time T_I [s] > 0, or None for no integral action.
    zeros : sequence of float
        The m lead zeros z_i [rad/s] > 0 (the D^m part).
    poles : sequence of float
        The n low-pass poles p_j [rad/s] > 0 (the T^n part), n > m (strictly proper).

    Returns
    -------
    TransferFunction
        C(s), positive: close the loop as delta = -C(s) Delta y.
    """
    kp = check_positive("kp", kp)
    zeros = [check_positive(f"zeros[{i}]", z) for i, z in enumerate(zeros)]
    poles = [check_positive(f"poles[{i}]", p) for i, p in enumerate(poles)]
    if len(poles) <= len(zeros):
        raise ValueError(
            f"poles: PIDmTn needs n > m (strictly proper), got n={len(poles)}, m={len(zeros)}"
        )
    num = np.array([kp])
    den = np.array([1.0])
    for z in zeros:
        num = np.polymul(num, [1.0 / z, 1.0])
    for p in poles:
        den = np.polymul(den, [1.0 / p, 1.0])
    C = ct.tf(num, den)
    if ti is not None:
        ti = check_positive("ti", ti)
        C = C * ct.tf([ti, 1.0], [ti, 0.0])  # 1 + 1/(T_I s)
    return C
