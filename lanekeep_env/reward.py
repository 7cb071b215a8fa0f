"""Reward of the lane-keeping env.

Per step (after the step, true signals):

.. math::
    c = w_{dy} \\left(\\frac{\\Delta y_S}{0.15}\\right)^2
      + w_{acc} \\left(\\frac{\\ddot y_S - v^2 \\rho_{ref}}{0.2 g}\\right)^2
      + w_{jerk} \\left(\\frac{\\dddot y_S}{2\\ \\mathrm{m/s^3}}\\right)^2
      + w_{rate} \\left(\\frac{\\dot\\delta}{0.5\\ \\mathrm{rad/s}}\\right)^2,
    \\qquad r = \\frac{1}{1 + c} \\in (0, 1].

- ``Delta y_S`` [m]: displacement at the sensor, relative to the 0.15 m requirement
  (section 2.2);
- ``ddot y_S - v^2 rho_ref`` [m/s^2]: lateral acceleration at S beyond what the road
  demands (eq. 9), relative to 0.2 g (eq. 10): comfort;
- ``dddot y_S`` [m/s^3]: lateral jerk, the backward difference of ``ddot y_S`` over the
  step: comfort;
- ``dot delta`` [rad/s]: rate of the applied steering command over the step.

The reward is positive at every step, so ending an episode early (termination at
|dy_S| > lane margin) never pays: it forfeits the positive reward of all remaining steps.
Weights are the ``reward_w_*`` fields of :class:`~lanekeep_env.scenarios.Scenario`. The
reward is computed in the env's compiled step (:func:`lanekeep_env.kernel.step_range`).
"""

from __future__ import annotations

from .requirements import REQUIREMENTS
from .road import A_REF_MAX

__all__ = ["ACC_REF", "DY_REF", "JERK_REF", "RATE_REF"]

#: Displacement scale [m]: the nominal displacement requirement (section 2.2,
#: ``REQUIREMENTS.dy_nominal_m``).
DY_REF = REQUIREMENTS.dy_nominal_m
#: Acceleration scale [m/s^2] (eq. 10).
ACC_REF = A_REF_MAX
#: Jerk scale [m/s^3] (a common ride-comfort limit).
JERK_REF = 2.0
#: Steering rate scale [rad/s].
RATE_REF = 0.5
