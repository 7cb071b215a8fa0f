"""The dual roles concept (section 4.1): G(s) = C(s) A(s) V_S(s) must stabilise 1/s^2.

- Case I: a long look-ahead d_S makes V_S(s) supply the phase lead, C is P-type. The
  paper's example: v = 40 m/s, d_S = 16.9 m ("minimum phase lead of 50 deg"), C = 0.03
  [rad/m], mu in {0.5, 1} (Fig. 12, left).
- Case II: d_S near d_S0 of eq. (23) (V_S about P-type), C a PIDmTn / higher-order lead.
  The paper's example: d_S = 5.8 m (= d_S0 at v = 40 m/s, mu = 0.5), C = 0.03 L(50).
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct

from .compensators import Lead, lead, pidmtn

__all__ = ["Case2Params", "case1_tf", "case2_lead", "case2_tf"]

#: The paper's Case I example (section 4.1, Fig. 12 left).
CASE1_D_S = 16.9  # [m]
CASE1_GAIN = 0.03  # [rad/m]
#: The paper's Case II example (section 4.1, Fig. 12 right).
CASE2_D_S = 5.8  # [m]


def case1_tf(gain: float = CASE1_GAIN) -> ct.TransferFunction:
    """Case I P controller C(s) = gain [rad/m] (close as delta = -C dy_S)."""
    return ct.tf(_check_gain(gain), 1)


def _check_gain(gain: float) -> float:
    gain = float(gain)
    if not gain > 0.0 or gain == float("inf"):
        raise ValueError(f"gain must be a finite number > 0 [rad/m], got {gain!r}")
    return gain


@dataclass(frozen=True)
class Case2Params:
    """Case II PIDmTn around L(50).

    Attributes
    ----------
    gain : float
        The paper's 0.03 [rad/m]: |C(j omega_m)| = gain at the lead band centre omega_m.
    phi_deg : float
        Lead phase over the band [deg] (the paper's L(50)).
    omega_lo, omega_hi : float
        Lead band [rad/s]; chosen to cover the cross-over frequencies of the loop over
        v = 10..40 m/s, mu = 0.5..1 (about 0.6-2.4 rad/s, measured) with a margin.
    sections : int
        Lead sections m.
    ti : float
        Integral time [s]: 1/T_I = omega_lo / 5, so that the I-term adds < 12 deg of lag
        at the band's lower edge ("does not interfere with stability", section 4.1).
    roll_off : float
        The extra (n = m + 1) roll-off pole [rad/s]: 5 omega_hi.
    """

    gain: float = 0.03
    phi_deg: float = 50.0
    omega_lo: float = 1.0
    omega_hi: float = 6.0
    sections: int = 3
    ti: float = 5.0
    roll_off: float = 30.0


def case2_lead(p: Case2Params | None = None) -> Lead:
    """The L(50) of Case II (see :func:`classical.compensators.lead`)."""
    p = p or Case2Params()
    return lead(p.phi_deg, p.omega_lo, p.omega_hi, p.sections)


def case2_tf(p: Case2Params | None = None) -> ct.TransferFunction:
    """Case II C(s) = gain L(50) (1 + 1/(T_I s)) / (s/p + 1), a PIDmTn with n = m + 1."""
    p = p or Case2Params()
    L = case2_lead(p)
    return pidmtn(_check_gain(p.gain) * L.gain, p.ti, L.zeros, (*L.poles, p.roll_off))
