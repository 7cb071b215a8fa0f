"""The requirements of the paper (docs/model.md, sections 2.2-2.3) as one object.

Every limit the project checks a steering loop against is defined here, once:
the classical designs' gain scheduling (:mod:`classical.schedule`), the loop audit's
verdicts (:mod:`studies.audit`), the evaluation's pass limits (a scenario's
:attr:`~lanekeep_env.scenarios.Scenario.dy_limit_m`), the training callbacks and the loop
loss of margin-aware training (:mod:`agents.loop_loss`) all read :data:`REQUIREMENTS` (or a
:class:`Requirements` passed in its place). A design that cannot reach a limit says so
relative to this object (e.g. ``classical.designs.SCHEDULE_PM_OFFSET_DEG``); it does not
define a second limit.

This module sits in :mod:`lanekeep_env`, the base package that ``classical``, ``agents``
and ``studies`` all import, and imports only :mod:`lanekeep_env.params`, so it can be
imported from anywhere without a cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .params import check_positive, check_v

__all__ = ["REQUIREMENTS", "Requirements"]


@dataclass(frozen=True)
class Requirements:
    r"""The paper's requirements on the lane-keeping loop, each limit once.

    Attributes
    ----------
    g : float
        Gravity ``g`` [m/s^2]: 9.81 (section 2.2, eq. 10).
    a_ref_max_g : float
        Reference lateral acceleration ``(a_ref)_max`` as a fraction of ``g`` [-]: 0.2
        (section 2.2, eq. 10). With it the largest curvature at speed ``v`` is
        ``(rho_ref)_max = 0.2 g / v^2`` (:meth:`rho_ref_max`), the nominal curvature step.
    dy_nominal_m : float
        Nominal displacement bound ``|Delta y_S|`` [m]: 0.15 (section 2.2), for the
        curvature step ``0.2 g / v^2`` and in bound (17); the pass limit of the ``nominal``
        and ``train`` scenarios.
    dy_extreme_m : float
        Extreme displacement bound [m]: 0.3 (section 2.2; abrupt mu changes, hard braking,
        curvature steps from left to right maximum); the pass limit of ``extreme``.
    bandwidth_max_hz : float
        Closed-loop bandwidth from ``ddot y_ref`` to ``ddot y_S`` must be below this [Hz]:
        5 (section 2.2, comfort: avoid the 5-10 Hz body resonance).
    phase_margin_min_deg : float
        Least phase margin ``PM`` [deg] of the loop broken at the steering command: 35,
        below the paper's aim. The paper asks the controller phase to exceed the phase of
        zero margin by at least 50 deg at crossover (section 3.2, Fig. 8: a phase margin of
        50 deg) and ``G(s)`` to give about 60 deg of phase lead at crossover (section 4.1;
        for the double integrator (9) that lead is the phase margin). With a 5 Hz actuator
        (eq. 8) and integral action the virtual look-ahead designs cannot reach 45 deg at
        every speed (measured; :mod:`classical.designs`), so this limit is a project choice,
        not the paper's number. 35 deg is the value the gain scheduling and the
        margin-aware training are built around; 30 deg, the bottom of the usual 30-60 deg
        design range, admits loops whose margin has shrunk by sampling. Consequence: the LQG
        design, tuned for 35 deg on the continuous loop, fails this verdict where its
        sampled margin is lower (worst 32.3 deg), and zeromod, which cannot reach it at
        all, is scheduled below it and fails it too (both visible in the audit).
    gain_margin_min_db : float
        Least upper gain margin [dB]: 6 (a factor of about 2, the usual design value); a
        lower gain margin, if the loop is conditionally stable, must be at most ``-6`` dB.
    disk_alpha_min : float
        Least balanced disk margin ``alpha`` [-] (``ct.disk_margins``, skew 0): 0.5, i.e.
        simultaneous gain in [0.6, 1.67] (about +-4.4 dB) and phase +-28 deg. Not one of the
        paper's numbers: the margin-aware training's target, and the ``disk_margin``
        verdict of the project's verdict set.
    damping_min : float
        Least closed-loop damping [-] that the margin-aware training demands of a policy
        (:func:`agents.loop_loss.default_requirements`, the checkpoint choice): 0.3. Not one
        of the paper's numbers: a fixed stand-in for the paper's
        damping requirement, ``D_p`` of the manually steered car (see
        ``damping_band_fraction``), which depends on ``v`` and ``mu`` (0.45-0.69 over
        v = 30-40 m/s, mu = 0.5-1) and which the audit's damping verdict checks. A policy
        that meets 0.3 may still fail that verdict.
    damping_band_fraction : float
        Closed-loop poles with natural frequency up to this fraction of the actuator
        bandwidth ``omega_a`` count for the least damping [-]: 0.5 (the actuator's own poles,
        damping 0.5 for the Butterworth of eq. 8, stay near ``omega_a`` in closed loop and
        are not the car's damping). The damping requirement itself (section 2.3: at least
        that of the manually steered car) is ``D_p`` of eq. (22), which depends on ``v`` and
        ``mu`` (:func:`lanekeep_env.analysis.pole_pair`).
    noise_rolloff_max_ratio : float
        Largest ratio of the controller's high-frequency displacement gain (5-50 Hz) to its
        gain at the gain crossover [-]: 0.5, i.e. 6 dB of roll-off (section 2.3: the
        controller must roll off beyond crossover, so that high-frequency displacement noise
        does not reach the actuator, and because the uncertain actuator cannot be relied on
        for it). The 5-50 Hz band: ``noise_band_lo_hz``, ``noise_band_hi_hz`` of
        :class:`studies.audit.AuditSettings`. The audit applies the same ratio to every
        signal the controller reads, each on its own (``rolloff_inputs``), and to the
        sum over the displacement sensors (``noise_rolloff``, the paper's case).
    phase_margin_paper_deg : float
        The paper's phase-margin aim [deg]: 50 (section 3.2, Fig. 8), the
        ``phase_margin_paper`` verdict of the paper's verdict set; ``phase_margin_min_deg``
        is the project's.
    damping_floor : float
        Least damping of *every* closed-loop pole [-], also those outside the damping band
        (the actuator's and the controller's fast modes; discrete poles by
        ``s = ln(z)/dt``, so a pole near ``z = -1`` rings at the Nyquist frequency with
        damping near 0): 0.3, the project's ``damping_min``. The actuator alone has 0.5
        (eq. 8); a mode of damping 0.3 has a resonance peak of 1.75 (4.9 dB).
    hf_gain_max_db : float
        Largest closed-loop gain ``|ddot y_S / ddot y_ref|`` [dB] at any frequency at or
        above ``bandwidth_max_hz``: -3 (the bandwidth requirement read as "stay below -3 dB
        above 5 Hz", which a first -3 dB point below 5 Hz does not imply).
    noise_rate_3sigma_fraction : float
        The env's sensor noise may drive the steering rate to at most this fraction of the
        rate limit at 3 sigma [-]: 0.5, i.e. RMS rate <= 0.5 * 0.6 / 3 = 0.1 rad/s with
        the default limit, so that noise alone leaves half the rate for steering.
    comfort_ay_max : float
        Ride comfort, ISO 11270 (lane keeping assistance systems): the lateral acceleration
        imposed by the system at most 3 m/s^2. The steering here is all the system's, so
        the whole lateral acceleration counts, the curve's steady ``v^2 rho_ref`` (at most
        0.2 g = 1.96 m/s^2 in the presets) included (:mod:`studies.evaluate`,
        ``peak_ay``).
    comfort_jerk_max, comfort_jerk_window_s : float
        ISO 11270: the lateral jerk, averaged over a moving window of 0.5 s, at most
        5 m/s^3 (:mod:`studies.evaluate`, ``jerk_0p5s``).

    Notes
    -----
    Bound (17), :meth:`bound17`:

    .. math:: |H(j\omega)| \le \frac{0.15}{0.2 g / v^2}\quad\forall \omega,

    the nominal displacement over the nominal curvature step (eq. 10, 17).
    """

    g: float = 9.81
    a_ref_max_g: float = 0.2
    dy_nominal_m: float = 0.15
    dy_extreme_m: float = 0.3
    bandwidth_max_hz: float = 5.0
    phase_margin_min_deg: float = 35.0
    gain_margin_min_db: float = 6.0
    disk_alpha_min: float = 0.5
    damping_min: float = 0.3
    damping_band_fraction: float = 0.5
    noise_rolloff_max_ratio: float = 0.5
    phase_margin_paper_deg: float = 50.0
    damping_floor: float = 0.3
    hf_gain_max_db: float = -3.0
    noise_rate_3sigma_fraction: float = 0.5
    comfort_ay_max: float = 3.0
    comfort_jerk_max: float = 5.0
    comfort_jerk_window_s: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "g",
            "a_ref_max_g",
            "dy_nominal_m",
            "dy_extreme_m",
            "bandwidth_max_hz",
            "gain_margin_min_db",
            "disk_alpha_min",
            "damping_min",
            "damping_band_fraction",
            "noise_rolloff_max_ratio",
            "damping_floor",
            "noise_rate_3sigma_fraction",
            "comfort_ay_max",
            "comfort_jerk_max",
            "comfort_jerk_window_s",
        ):
            check_positive(name, getattr(self, name))
        for name in ("phase_margin_min_deg", "phase_margin_paper_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value < 90):
                raise ValueError(
                    f"{name} (least phase margin [deg]) must lie in (0, 90), got {value!r}"
                )
        if not (math.isfinite(self.hf_gain_max_db) and self.hf_gain_max_db <= 0.0):
            raise ValueError(
                "hf_gain_max_db (closed-loop gain above the bandwidth limit [dB]) must be a "
                f"finite number <= 0, got {self.hf_gain_max_db!r}"
            )
        if self.dy_extreme_m < self.dy_nominal_m:
            raise ValueError(
                f"dy_extreme_m ({self.dy_extreme_m!r} m) must be >= dy_nominal_m "
                f"({self.dy_nominal_m!r} m)"
            )

    @property
    def a_ref_max(self) -> float:
        """``(a_ref)_max = 0.2 g`` [m/s^2] (eq. 10)."""
        return self.a_ref_max_g * self.g

    @property
    def hf_gain_max(self) -> float:
        """:attr:`hf_gain_max_db` as a factor [-] (-3 dB: 0.708)."""
        return 10.0 ** (self.hf_gain_max_db / 20.0)

    def noise_rate_rms_max(self, delta_rate_max: float) -> float:
        """Largest noise-driven RMS steering rate [rad/s] for the rate limit
        ``delta_rate_max`` [rad/s]: ``noise_rate_3sigma_fraction * delta_rate_max / 3``."""
        return self.noise_rate_3sigma_fraction * delta_rate_max / 3.0

    @property
    def gain_margin_min(self) -> float:
        """:attr:`gain_margin_min_db` as a factor [-] (6 dB: 1.995)."""
        return 10.0 ** (self.gain_margin_min_db / 20.0)

    def rho_ref_max(self, v: float) -> float:
        """The nominal curvature step ``(rho_ref)_max = 0.2 g / v^2`` [1/m] at ``v`` [m/s]
        (eq. 10)."""
        return self.a_ref_max / check_v(v) ** 2

    def bound17(self, v: float) -> float:
        """Bound (17) on ``|H(j omega)|`` at speed ``v`` [m/s]: ``0.15 / (0.2 g / v^2)``
        [m per 1/m]."""
        return self.dy_nominal_m / self.rho_ref_max(v)


#: The project's requirements (the paper's values; see :class:`Requirements`).
REQUIREMENTS = Requirements()
