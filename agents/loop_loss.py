"""The paper's loop requirements as a differentiable loss of a learned policy's weights.

At the operating point ``o*`` (the lane centre, zero history, see
:func:`agents.linearize.operating_observation`) the deployed policy's Jacobian
``J = d a / d o`` is taken by autograd with ``create_graph=True`` through VecNormalize
(mean ``m``, variance ``s^2``, clip ``c``: ``n = clip((o - m) / sqrt(s^2 + eps), +-c)``),
the actor and its squash / clip, so that everything below is differentiable with respect to
the actor's weights. ``K = delta_max J`` is the linearized policy's gain on the observation.

Controller frequency response
    The observation is a linear dynamic map of the raw signals ``y`` and of the policy's own
    past commands (:meth:`lanekeep_env.observation.ObservationBuilder.linear_map`):
    ``o(z) = M_y(z) y + M_d(z) delta``. With ``delta = K o`` the controller from the signals
    is ``C(z) = K M_y(z) / (1 - K M_d(z))`` (the command history closes an internal loop,
    the same algebra as :func:`agents.linearize.linearize`), on the grid ``z = exp(j w dt)``.
Training plants
    For each point ``(v, mu, actuator_hz)`` of the spec: the plant of
    :func:`lanekeep_env.plant.lateral_plant_ss` with the run's sensor geometry, sampled with
    a zero-order hold at ``dt`` as the env does, precomputed once as complex arrays: the
    response of every observed signal to ``delta`` (``dy_S``, ``dy_T``, ``r``; 0 for
    ``rho_ref`` and ``v``) and to ``rho_ref`` (``rho_ref`` itself: 1).
Loop
    ``L = -sum_s C_s P_s`` over the observed signals, broken at the steering command (the
    audit's loop, :func:`lanekeep_env.loop_analysis.build_closed_loop`); ``S = 1 / (1 + L)``.
    ``H = dy_S / rho_ref = P_dyS,rho + P_dyS,delta (sum_s C_s P_s,rho) / (1 + L)``: the
    curvature response with the curvature-preview feedforward included.
Metrics (per point, all torch scalars; the audit's definitions)
    ``spectral_radius``: max |eig| of the closed-loop state matrix (plant x observation
    shift register); ``min_damping``: least ``-Re(s)/|s|`` of its poles ``s = ln(z)/dt`` with
    ``|s| <= damping_band_fraction * 2 pi actuator_hz`` (poles at z = 0 excluded);
    ``disk_alpha = 1 / max |S - 1/2|`` (balanced disk margin, skew 0); ``phase_margin_deg``:
    the worst (least) phase margin over the gain crossovers, ``angle(-L)`` there
    (log-linear interpolation between grid points), as the audit takes it;
    ``gain_margin_up`` / ``_down``: the smallest factor > 1 / largest < 1 of ``1/|L|`` at
    the phase crossovers (``Im L`` changes sign with ``Re L < 0``; none: inf / 0);
    ``H_ratio = max |H| / bound (17)``.
Penalties (:func:`loop_penalty`)
    Squared hinges of the relative deficits, each weighted (:class:`LoopSpec` ``weights``):
    ``stability``: ``(spectral_radius - rho_max) / (1 - rho_max)`` above 0;
    ``disk``: ``(alpha_min - alpha) / alpha_min``; ``damping``: ``(zeta_min - zeta) /
    zeta_min``; ``H``: ``H_ratio - H_ratio_max``; ``phase``: ``(pm_min - pm) / pm_min``;
    ``gain``: ``(gm_min_db - gm_db) / gm_min_db`` for the upper margin and the same for the
    lower one (``-20 log10 gm_down``); ``step_action``: ``(step_action - step_action_max) /
    step_action_max`` above 0. Summed over the points (the worst point dominates).
Nominal-step action (``step_action``)
    The peak ``max_k |a* + K dxi_k / delta_max|`` of the linearized policy's normalized
    action (trim ``a*`` included) over the first ``step_horizon_s`` of the linear closed
    loop's response to the nominal curvature step ``0.2 g / v^2`` (eq. 10), from rest at the
    operating point (state matrix above; the step enters the plant and the ``rho_ref``
    signal). It measures how far the nominal step drives the policy from its operating
    point in the units of its squash or clip: a ``tanh`` squash (SAC) departs from its
    linearization by ``1 - tanh(x)/x`` at an excursion ``x`` of its argument (10 % at
    ``x = 0.57``, near zero trim ``x`` is the normalized action), a clip (PPO) acts from
    ``|a| = 1``. Its penalty (weight 0 unless a preset asks) keeps the nominal step inside
    the range where the linearization, and so the audit, describes the policy
    (:mod:`agents.validity`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import control as ct
import numpy as np

from lanekeep_env.loop_analysis import FEEDBACK_INPUTS, freqresp
from lanekeep_env.params import (
    ActuatorParams,
    SensorGeometry,
    check_actuator_hz,
    check_mu,
    check_positive,
    check_v,
)
from lanekeep_env.plant import PLANT_OUTPUTS, lateral_plant_ss
from lanekeep_env.requirements import REQUIREMENTS

__all__ = [
    "LoopModel",
    "LoopSpec",
    "actor_forward",
    "closed_loop_matrix",
    "default_requirements",
    "default_targets",
    "eig_metrics",
    "loop_metrics",
    "loop_penalty",
    "policy_gain",
]

_TARGET_KEYS = (
    "rho_max",
    "alpha_min",
    "zeta_min",
    "H_ratio_max",
    "pm_min_deg",
    "gm_min_db",
    "step_action_max",
)
_WEIGHT_KEYS = ("stability", "disk", "damping", "H", "phase", "gain", "step_action")
#: Requirement keys of the checkpoint choice; ``step_action_max`` is optional (no default).
_REQUIREMENT_KEYS = (
    "alpha_min",
    "zeta_min",
    "H_ratio_max",
    "pm_min_deg",
    "gm_min_db",
    "step_action_max",
)
#: Headroom of the default training targets over the requirements (the loss aims a little
#: beyond what the checkpoint choice demands): [deg], [dB], [-], [-], [-].
TARGET_HEADROOM = {
    "pm_min_deg": 3.0,
    "gm_min_db": 0.5,
    "alpha_min": 0.05,
    "zeta_min": 0.02,
    "H_ratio_max": -0.05,
}


def default_requirements() -> dict[str, float]:
    """The musts of the margin-aware training, from
    :data:`~lanekeep_env.requirements.REQUIREMENTS`: PM, GM and disk margin as there,
    ``||H|| <= bound (17)`` and the least damping ``damping_min``."""
    return {
        "alpha_min": REQUIREMENTS.disk_alpha_min,
        "zeta_min": REQUIREMENTS.damping_min,
        "H_ratio_max": 1.0,
        "pm_min_deg": REQUIREMENTS.phase_margin_min_deg,
        "gm_min_db": REQUIREMENTS.gain_margin_min_db,
    }


def default_targets() -> dict[str, float]:
    """The default training targets: :func:`default_requirements` plus
    :data:`TARGET_HEADROOM`, the spectral-radius bound ``rho_max`` 0.995 and the nominal
    step's peak action ``step_action_max`` 1 (the clip; its weight is 0 by default)."""
    req = default_requirements()
    return {
        "rho_max": 0.995,
        "step_action_max": 1.0,
        **{k: req[k] + TARGET_HEADROOM[k] for k in req},
    }


@dataclass(frozen=True)
class LoopSpec:
    """The loop loss of a preset (``loop:`` in the preset YAML).

    Attributes
    ----------
    v, mu, actuator_hz : tuple of float
        Training plants: every combination [m/s, -, Hz].
    targets : dict
        ``rho_max`` (closed-loop spectral radius bound, < 1), ``alpha_min`` (disk margin),
        ``zeta_min`` (least closed-loop damping), ``H_ratio_max`` (``||H|| / bound``),
        ``pm_min_deg`` [deg], ``gm_min_db`` [dB], ``step_action_max`` (peak normalized
        action of the nominal step, module docstring).
    weights : dict
        Weight of each penalty (``stability``, ``disk``, ``damping``, ``H``, ``phase``,
        ``gain``, ``step_action``; the last 0 by default), >= 0.
    mode : str
        ``"augment"``: the loop loss is added to the actor loss of SB3's own optimizer
        steps (every ``every``-th step its gradient, times ``coef``, clipped to
        ``grad_clip``, is added to the actor's gradient before the step: one optimizer, so
        ``coef`` sets the trade-off between reward and margins). ``"steps"``: separate Adam
        steps on the loop loss alone after each update (``steps``, ``learning_rate``; two
        optimizers whose normalized steps fight, measured to lose against PPO's own).
    coef : float
        Factor of the loop loss.
    grad_clip : float
        Largest norm of the loop loss's gradient added in ``augment`` mode.
    steps : int
        ``steps`` mode: extra actor gradient steps on the loop loss after each SB3 update.
    every : int
        ``augment``: every ``every``-th optimizer step; ``steps``: after every ``every``-th
        update (SAC updates every env step).
    start_steps : int
        No loop steps before this many env steps: the RL objective alone first finds a
        policy that stays in the lane, the loop loss then shapes its margins (the loss
        applied from the first update kept PPO from learning to stay in the lane within
        450k steps, seed 0).
    pretrain_steps : int
        Extra steps at the first update of a new run (after the first rollout, so that
        VecNormalize's statistics are those of real observations): a random actor's
        linearization is unstable, and these bring it to the targets' region first.
    smoothness : float
        Weight of the Jacobian-consistency term ``mean_i ||J(o_i) - J(o*)||^2 / ||J(o*)||^2``
        over observations ``o_i`` of the last rollout (0: off): it keeps the policy close
        to its linearization where it operates, so that the audited margins hold there.
    smoothness_samples : int
        Observations drawn for that term per step.
    learning_rate : float
        Adam step size of those steps.
    requirements : dict
        The requirement levels of the checkpoint choice (:func:`agents.loop_training.meets`):
        every point stable, worst phase margin >= ``pm_min_deg``, gain margins >=
        ``gm_min_db`` up and down, disk alpha >= ``alpha_min``, least damping >= ``zeta_min``,
        ``||H|| / bound <= H_ratio_max`` (defaults: :func:`default_requirements`, the
        PM, GM and disk margin of ``REQUIREMENTS``, damping ``REQUIREMENTS.damping_min``,
        ||H|| <= bound (17)); optional ``step_action_max``: the nominal step's peak
        normalized action at most this at every point.
        The default ``targets`` are these plus :data:`TARGET_HEADROOM`
        (:func:`default_targets`).
    n_omega : int
        Frequency grid points (log-spaced from 1e-3 rad/s to the Nyquist frequency).
    damping_band_fraction : float
        Poles up to this fraction of the actuator bandwidth count for the damping (the
        audit's, ``Requirements.damping_band_fraction``).
    step_horizon_s : float
        Length of the nominal step response of ``step_action`` [s]. The peak comes from
        the curvature feedforward within a few samples of the step (robust PPO at
        v = 40, mu = 1, 5 Hz: 0.083 rad 0.06 s after the step, 0.010 rad in the steady
        curve); each second costs about 10 ms per loss evaluation at 12 plants.
    """

    v: tuple[float, ...] = (40.0,)
    mu: tuple[float, ...] = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    actuator_hz: tuple[float, ...] = (5.0, 10.0)
    targets: Mapping[str, float] = field(default_factory=default_targets)
    weights: Mapping[str, float] = field(
        default_factory=lambda: {
            "stability": 10.0,
            "disk": 1.0,
            "damping": 1.0,
            "H": 1.0,
            "phase": 1.0,
            "gain": 1.0,
            "step_action": 0.0,
        }
    )
    requirements: Mapping[str, float] = field(default_factory=default_requirements)
    mode: str = "augment"
    coef: float = 1.0
    grad_clip: float = 0.5
    steps: int = 1
    every: int = 1
    start_steps: int = 0
    pretrain_steps: int = 0
    smoothness: float = 0.0
    smoothness_samples: int = 256
    learning_rate: float = 3e-4
    n_omega: int = 1500
    damping_band_fraction: float = REQUIREMENTS.damping_band_fraction
    step_horizon_s: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "v", tuple(check_v(x) for x in self.v))
        object.__setattr__(self, "mu", tuple(check_mu(x) for x in self.mu))
        object.__setattr__(
            self,
            "actuator_hz",
            tuple(check_actuator_hz(x, "loop.actuator_hz") for x in self.actuator_hz),
        )
        if not (self.v and self.mu and self.actuator_hz):
            raise ValueError("loop: v, mu and actuator_hz must each hold at least one value")
        for name, keys, table in (
            ("targets", _TARGET_KEYS, self.targets),
            ("weights", _WEIGHT_KEYS, self.weights),
        ):
            unknown = sorted(set(table) - set(keys))
            if unknown:
                raise ValueError(f"loop.{name}: unknown key(s) {unknown}; allowed: {list(keys)}")
            for k, x in table.items():
                if not (isinstance(x, (int, float)) and math.isfinite(x) and x >= 0):
                    raise ValueError(f"loop.{name}.{k} must be a finite number >= 0, got {x!r}")
        req_keys = _REQUIREMENT_KEYS
        unknown = sorted(set(self.requirements) - set(req_keys))
        if unknown:
            raise ValueError(
                f"loop.requirements: unknown key(s) {unknown}; allowed: {list(req_keys)}"
            )
        req = {**default_requirements(), **self.requirements}
        for k, x in req.items():
            if not (isinstance(x, (int, float)) and math.isfinite(x) and x >= 0):
                raise ValueError(f"loop.requirements.{k} must be a finite number >= 0, got {x!r}")
        object.__setattr__(self, "requirements", req)
        t = {**default_targets(), **self.targets}
        w = {**LoopSpec.__dataclass_fields__["weights"].default_factory(), **self.weights}
        if not 0 < t["rho_max"] < 1:
            raise ValueError(f"loop.targets.rho_max must lie in (0, 1), got {t['rho_max']}")
        for k in ("alpha_min", "zeta_min", "pm_min_deg", "gm_min_db", "step_action_max"):
            check_positive(f"loop.targets.{k}", t[k])
        if "step_action_max" in req:
            check_positive("loop.requirements.step_action_max", req["step_action_max"])
        check_positive("loop.step_horizon_s", self.step_horizon_s)
        object.__setattr__(self, "targets", t)
        object.__setattr__(self, "weights", w)
        check_positive("loop.coef", self.coef)
        check_positive("loop.grad_clip", self.grad_clip)
        if self.mode not in ("augment", "steps"):
            raise ValueError(f"loop.mode must be 'augment' or 'steps', got {self.mode!r}")
        check_positive("loop.learning_rate", self.learning_rate)
        check_positive("loop.damping_band_fraction", self.damping_band_fraction)
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 0:
            raise ValueError(f"loop.steps must be an integer >= 0, got {self.steps!r}")
        for name in ("start_steps", "pretrain_steps", "smoothness_samples"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, int) or x < 0:
                raise ValueError(f"loop.{name} must be an integer >= 0, got {x!r}")
        if not (math.isfinite(self.smoothness) and self.smoothness >= 0):
            raise ValueError(f"loop.smoothness must be a finite number >= 0, got {self.smoothness}")
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise ValueError(f"loop.every must be an integer >= 1, got {self.every!r}")
        if isinstance(self.n_omega, bool) or not isinstance(self.n_omega, int) or self.n_omega < 50:
            raise ValueError(f"loop.n_omega must be an integer >= 50, got {self.n_omega!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LoopSpec:
        """From the preset's ``loop:`` mapping (unknown keys are refused, named)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"loop: unknown key(s) {unknown}; allowed: {sorted(known)}")
        d = dict(data)
        for k in ("v", "mu", "actuator_hz"):
            if k in d:
                vals = d[k] if isinstance(d[k], (list, tuple)) else [d[k]]
                d[k] = tuple(float(x) for x in vals)
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("v", "mu", "actuator_hz"):
            d[k] = list(d[k])
        return d

    @property
    def points(self) -> list[tuple[float, float, float]]:
        """Every ``(v, mu, actuator_hz)``."""
        return [(a, b, c) for a in self.v for b in self.mu for c in self.actuator_hz]


def _freqresp(A, B, C, D, dt: float, omega: np.ndarray) -> np.ndarray:
    """``C (zI - A)^-1 B + D`` at ``z = exp(j omega dt)``: (n_omega, outputs, inputs)."""
    return freqresp(ct.ss(A, B, C, D, dt), omega)


class LoopModel:
    """Everything of the loop loss that does not depend on the weights, precomputed.

    Parameters
    ----------
    builder : ObservationBuilder
        The run's observation (signals, history, command history, delta_max, dt).
    geometry : SensorGeometry
        The run's sensor positions (``d_s``, ``d_t``).
    spec : LoopSpec
    vehicle : VehicleParams, optional
    omega : ndarray, optional
        Frequency grid [rad/s], below pi/dt (default ``spec.n_omega`` log-spaced points
        from 1e-3 to just below pi/dt).
    """

    def __init__(
        self,
        builder,
        geometry: SensorGeometry,
        spec: LoopSpec,
        vehicle=None,
        *,
        omega: np.ndarray | None = None,
    ) -> None:
        import torch

        self.spec, self.builder, self.dt = spec, builder, float(builder.dt)
        sig = list(builder.signals)
        S = len(sig)
        dt = self.dt
        w_nyq = math.pi / dt * (1 - 1e-6)
        if omega is None:
            self.omega = np.geomspace(1e-3, w_nyq, spec.n_omega)
        else:
            self.omega = w = np.asarray(omega, dtype=float)
            if not (w.ndim == 1 and np.all(w > 0) and w[-1] < math.pi / dt):
                raise ValueError("omega: a 1-D grid of positive frequencies below pi/dt")
        M = builder.linear_map()
        if np.any(M.D[:, S] != 0.0):
            raise ValueError("observation depends on the current command: algebraic loop")
        Mo = _freqresp(M.A, M.B, M.C, M.D, dt, self.omega)  # (nw, dim, S+1)
        c128 = torch.complex128
        self.Mo_y = torch.as_tensor(Mo[:, :, :S], dtype=c128)
        self.Mo_d = torch.as_tensor(Mo[:, :, S], dtype=c128)
        f64 = torch.float64
        self.A_o = torch.as_tensor(M.A, dtype=f64)
        self.B_oy = torch.as_tensor(M.B[:, :S], dtype=f64)
        self.B_od = torch.as_tensor(M.B[:, S:], dtype=f64)
        self.C_o = torch.as_tensor(M.C, dtype=f64)
        self.D_oy = torch.as_tensor(M.D[:, :S], dtype=f64)
        out = {name: i for i, name in enumerate(PLANT_OUTPUTS)}
        self.plants = []
        for v, mu, hz in spec.points:
            P = ct.sample_system(
                lateral_plant_ss(v, mu, vehicle, geometry, ActuatorParams(hz)), dt, method="zoh"
            )
            if np.any(P.D[:, 0] != 0.0):
                raise ValueError("plant must be strictly proper from delta")
            Pf = _freqresp(P.A, P.B, P.C, P.D, dt, self.omega)  # (nw, outputs, 2)
            Pd = np.zeros((len(self.omega), S), complex)
            Pr = np.zeros((len(self.omega), S), complex)
            Cs = np.zeros((S, P.nstates))
            Dr = np.zeros((S, 1))  # the signals' direct response to rho_ref
            for j, s in enumerate(sig):
                if s in FEEDBACK_INPUTS:
                    Pd[:, j], Pr[:, j] = Pf[:, out[s], 0], Pf[:, out[s], 1]
                    Cs[j], Dr[j, 0] = P.C[out[s]], P.D[out[s], 1]
                elif s == "rho_ref":
                    Pr[:, j], Dr[j, 0] = 1.0, 1.0
            self.plants.append(
                {
                    "point": (v, mu, hz),
                    "Pd": torch.as_tensor(Pd, dtype=c128),
                    "Pr": torch.as_tensor(Pr, dtype=c128),
                    "dyS_d": torch.as_tensor(Pf[:, out["dy_S"], 0], dtype=c128),
                    "dyS_r": torch.as_tensor(Pf[:, out["dy_S"], 1], dtype=c128),
                    "ayS_d": torch.as_tensor(Pf[:, out["ay_S"], 0], dtype=c128),
                    "ayS_r": torch.as_tensor(Pf[:, out["ay_S"], 1], dtype=c128),
                    "C_dyS": torch.as_tensor(P.C[[out["dy_S"]]], dtype=f64),
                    "D_dyS_r": float(P.D[out["dy_S"], 1]),
                    "Ap": torch.as_tensor(P.A, dtype=f64),
                    "Bd": torch.as_tensor(P.B[:, :1], dtype=f64),
                    "Cs": torch.as_tensor(Cs, dtype=f64),
                    "Br": torch.as_tensor(P.B[:, 1:2], dtype=f64),
                    "Dr": torch.as_tensor(Dr, dtype=f64),
                    "rho_nominal": REQUIREMENTS.rho_ref_max(v),
                    "bound": REQUIREMENTS.bound17(v),
                    "band": spec.damping_band_fraction * 2 * math.pi * hz,
                }
            )
        self.step_samples = max(1, round(spec.step_horizon_s / dt))


def _interp_crossings(x: Any):
    """Indices and fractions ``t`` where ``x`` changes sign between grid points."""
    import torch

    idx = torch.nonzero((x[:-1] * x[1:]) < 0).flatten()
    t = x[idx] / (x[idx] - x[idx + 1])
    return idx, t


def _f(x) -> float:
    """A torch scalar's value (no graph)."""
    return float(x.detach())


def _eig_metrics(A, dt: float, band: float):
    """Spectral radius and least damping (poles with ``|s| <= band``) of the discrete state
    matrix ``A`` (torch, float64): :func:`eig_metrics` without the damping of all poles."""
    rho, zeta_band, _ = eig_metrics(A, dt, band)
    return rho, zeta_band


def eig_metrics(A, dt: float, band: float):
    """Spectral radius, least damping of the poles with ``|s| <= band`` and least damping
    of all poles (``s = ln(z)/dt``; poles with ``|z| <= 1e-9``, the shift registers', have
    damping 1 and are left out) of the discrete state matrix ``A`` (torch, float64). The
    eigenvalues are found by scipy; the selected ones are written as
    ``lam0 + u^H (A - A0) w / (u^H w)`` (first-order perturbation with left and right
    eigenvectors ``u``, ``w``): the value is exact and the gradient is that of the
    eigenvalue, without the full decomposition's backward, which fails on the repeated
    zero eigenvalues of the shift registers. NaN where no pole qualifies. Without a
    gradient to carry (``A`` needs none, or autograd is off), the eigenvalues alone."""
    import scipy.linalg
    import torch

    A0 = A.detach().numpy()
    grad = A.requires_grad and torch.is_grad_enabled()
    if grad:
        lam, vl, vr = scipy.linalg.eig(A0, left=True, right=True)
    else:
        lam = scipy.linalg.eigvals(A0)
    mag = np.abs(lam)
    nz = mag > 1e-9
    s = np.full(lam.shape, -np.inf + 0j)
    s[nz] = np.log(lam[nz]) / dt
    wn = np.abs(s)
    with np.errstate(invalid="ignore"):
        zeta = np.where(nz, -s.real / np.where(nz, wn, 1.0), 1.0)
    dA = (A - torch.as_tensor(A0)).to(torch.complex128) if grad else None

    def eig(i: int):
        if not grad:
            return torch.tensor(complex(lam[i]), dtype=torch.complex128)
        u, w = vl[:, i], vr[:, i]
        ut = torch.as_tensor(u.conj(), dtype=torch.complex128)
        wt = torch.as_tensor(w, dtype=torch.complex128)
        return complex(lam[i]) + (ut @ dA @ wt) / complex(u.conj() @ w)

    rho = torch.abs(eig(int(np.argmax(mag))))

    def least(sel: np.ndarray):
        idx = np.flatnonzero(sel)
        if len(idx) == 0:
            return torch.tensor(math.nan, dtype=torch.float64)
        sj = torch.log(eig(int(idx[np.argmin(zeta[idx])]))) / dt
        return -sj.real / torch.abs(sj)

    return rho, least(nz & (wn <= band)), least(nz)


def _step_action_peaks(model: LoopModel, KC, KD, A_cl: list, a_star: float):
    """``step_action`` of the module docstring at every plant (``KC = K C_o``, ``KD = K
    D_oy``, closed-loop state matrices ``A_cl``, stacked: one batched recursion over the
    horizon)."""
    import torch

    A = torch.stack(A_cl)
    B, C, D = [], [], []
    for p in model.plants:
        KDr = KD @ p["Dr"]  # (1, 1)
        B.append(
            p["rho_nominal"]
            * torch.cat([p["Br"] + p["Bd"] @ KDr, model.B_oy @ p["Dr"] + model.B_od @ KDr], dim=0)
        )
        C.append(torch.cat([KD @ p["Cs"], KC], dim=1))
        D.append(p["rho_nominal"] * KDr)
    B, C, D = torch.stack(B), torch.stack(C), torch.stack(D)
    x = torch.zeros_like(B)
    peak = torch.zeros((len(A_cl),), dtype=torch.float64)
    delta_max = float(model.builder.delta_max)
    for _ in range(model.step_samples):
        a = torch.abs(a_star + ((C @ x) + D)[:, 0, 0] / delta_max)
        peak = torch.maximum(peak, a)
        x = A @ x + B
    return peak


def closed_loop_matrix(model: LoopModel, p: Mapping[str, Any], KC, KD):
    """The closed loop's state matrix at the plant ``p`` of ``model`` (torch): plant states
    ``x_p``, then the observation's ``xi``; ``KC = K C_o``, ``KD = K D_oy``."""
    import torch

    KDC = KD @ p["Cs"]
    return torch.cat(
        [
            torch.cat([p["Ap"] + p["Bd"] @ KDC, p["Bd"] @ KC], dim=1),
            torch.cat(
                [model.B_oy @ p["Cs"] + model.B_od @ KDC, model.A_o + model.B_od @ KC], dim=1
            ),
        ],
        dim=0,
    )


def loop_metrics(
    model: LoopModel, K, a_star: float = 0.0, *, step_action: bool = True
) -> list[dict[str, Any]]:
    """The metrics of the module docstring at every training plant, as torch scalars.

    Parameters
    ----------
    model : LoopModel
    K : torch.Tensor (dim,)
        ``delta_max * d a / d o`` [rad per observation unit], float64, possibly carrying a
        graph to the weights.
    a_star : float
        The policy's normalized action at the operating point (its trim), for
        ``step_action``.
    step_action : bool
        Compute ``step_action`` (about 10 ms at 12 plants; the training loss skips it when
        its weight is 0).
    """
    import torch

    K = K.reshape(1, -1).to(torch.float64)
    Kc = K.to(torch.complex128)[0]
    Ky = torch.einsum("d,wds->ws", Kc, model.Mo_y)
    Kd = torch.einsum("d,wd->w", Kc, model.Mo_d)
    Cy = Ky / (1.0 - Kd)[:, None]  # controller, per signal (nw, S)
    KC = K @ model.C_o
    KD = K @ model.D_oy
    dt = model.dt
    out, A_cl = [], []
    for p in model.plants:
        L = -(Cy * p["Pd"]).sum(dim=1)
        onepL = 1.0 + L
        Sens = 1.0 / onepL
        u_r = (Cy * p["Pr"]).sum(dim=1) / onepL
        H = p["dyS_r"] + p["dyS_d"] * u_r
        alpha = 1.0 / torch.max(torch.abs(Sens - 0.5))
        H_ratio = torch.max(torch.abs(H)) / p["bound"]
        A = closed_loop_matrix(model, p, KC, KD)
        A_cl.append(A)
        rho, min_damping = _eig_metrics(A, dt, p["band"])
        # margins from the frequency response (log-linear interpolation)
        g = torch.log(torch.abs(L))
        ph = torch.angle(-L)
        i, t = _interp_crossings(g)
        pms = []
        for ii, tt in zip(i.tolist(), t, strict=True):
            d = ph[ii + 1] - ph[ii]
            if abs(float(d.detach())) > math.pi:  # the phase wraps between the two points
                continue
            pms.append(torch.rad2deg(ph[ii] + tt * d))
        pm = min(pms, key=_f) if pms else torch.tensor(math.inf)  # the worst, as the audit
        j, u = _interp_crossings(L.imag)
        gms = []
        for jj, uu in zip(j.tolist(), u, strict=True):
            if _f(L.real[jj]) < 0 and _f(L.real[jj + 1]) < 0:
                gms.append(torch.exp(-(g[jj] + uu * (g[jj + 1] - g[jj]))))
        ups = [x for x in gms if _f(x) > 1.0]
        downs = [x for x in gms if _f(x) < 1.0]
        gm_up = min(ups, key=_f) if ups else torch.tensor(math.inf)
        gm_down = max(downs, key=_f) if downs else torch.tensor(0.0)
        out.append(
            {
                "point": p["point"],
                "spectral_radius": rho,
                "stable": bool(rho < 1.0),
                "disk_alpha": alpha,
                "H_ratio": H_ratio,
                "min_damping": min_damping,
                "phase_margin_deg": pm,
                "gain_margin_up": gm_up,
                "gain_margin_down": gm_down,
            }
        )
    if step_action:
        peaks = _step_action_peaks(model, KC, KD, A_cl, float(a_star))
        for m, peak in zip(out, peaks, strict=True):
            m["step_action"] = peak
    return out


def loop_penalty(metrics: Sequence[Mapping[str, Any]], spec: LoopSpec):
    """The weighted penalties of the module docstring, summed over the points; also the
    per-term sums (floats) for logging."""
    import torch

    t, w = spec.targets, spec.weights
    relu = torch.relu
    terms = {k: torch.zeros((), dtype=torch.float64) for k in _WEIGHT_KEYS}
    for m in metrics:
        terms["stability"] = (
            terms["stability"]
            + relu((m["spectral_radius"] - t["rho_max"]) / (1 - t["rho_max"])) ** 2
        )
        terms["disk"] = (
            terms["disk"] + relu((t["alpha_min"] - m["disk_alpha"]) / t["alpha_min"]) ** 2
        )
        if torch.isfinite(m["min_damping"]):
            terms["damping"] = (
                terms["damping"] + relu((t["zeta_min"] - m["min_damping"]) / t["zeta_min"]) ** 2
            )
        terms["H"] = terms["H"] + relu(m["H_ratio"] - t["H_ratio_max"]) ** 2
        if torch.isfinite(m["phase_margin_deg"]):
            terms["phase"] = (
                terms["phase"]
                + relu((t["pm_min_deg"] - m["phase_margin_deg"]) / t["pm_min_deg"]) ** 2
            )
        gmin = t["gm_min_db"]
        if torch.isfinite(m["gain_margin_up"]):
            up_db = 20 * torch.log10(m["gain_margin_up"])
            terms["gain"] = terms["gain"] + relu((gmin - up_db) / gmin) ** 2
        if _f(m["gain_margin_down"]) > 0:
            down_db = -20 * torch.log10(m["gain_margin_down"])
            terms["gain"] = terms["gain"] + relu((gmin - down_db) / gmin) ** 2
        if "step_action" in m and w["step_action"] > 0:
            amax = t["step_action_max"]
            terms["step_action"] = (
                terms["step_action"] + relu((m["step_action"] - amax) / amax) ** 2
            )
    total = sum(w[k] * terms[k] for k in _WEIGHT_KEYS)
    return total, {k: _f(v) for k, v in terms.items()}


def actor_forward(model, algo: str):
    """The live deterministic actor of an SB3 model as a torch function of the normalized
    observation (float32 modules, differentiable in the weights): PPO's Gaussian mean, SAC's
    ``tanh`` of the mean, TD3's actor; returns ``(fn, kind)`` as
    :func:`agents.linearize.actor_function` does."""
    import torch

    pol = model.policy
    if algo == "ppo":
        return (
            lambda n: pol.action_net(pol.mlp_extractor.forward_actor(pol.pi_features_extractor(n)))[
                :, 0
            ]
        ), "clip"
    if algo == "sac":
        a = pol.actor
        return (lambda n: torch.tanh(a.mu(a.latent_pi(a.features_extractor(n))))[:, 0]), "squash"
    if algo == "td3":
        a = pol.actor
        return (lambda n: a.mu(a.features_extractor(n))[:, 0]), "squash"
    raise ValueError(f"algo must be one of ppo, sac, td3, got {algo!r}")


def policy_gain(
    fn,
    kind: str,
    o_star: np.ndarray,
    obs_mean: np.ndarray,
    obs_var: np.ndarray,
    clip_obs: float,
    epsilon: float,
    delta_max: float,
    *,
    create_graph: bool = True,
    dtype=None,
):
    """``K = delta_max d a / d o`` at the raw observation ``o_star`` through VecNormalize
    and the actor ``fn`` (float32 forward, Jacobian cast to float64); graph kept for the
    weights' gradient if ``create_graph`` (``dtype``: the modules' float type, default
    float32). Returns ``(K, a_star)``."""
    import torch

    dtype = torch.float32 if dtype is None else dtype
    std = np.sqrt(np.asarray(obs_var, dtype=np.float64) + epsilon)
    n_raw = (np.asarray(o_star, dtype=np.float64) - obs_mean) / std
    inside = np.abs(n_raw) < clip_obs  # the clip's derivative
    n = torch.as_tensor(np.clip(n_raw, -clip_obs, clip_obs)[None], dtype=dtype)
    n.requires_grad_(True)
    a = fn(n)
    (g,) = torch.autograd.grad(a.sum(), n, create_graph=create_graph)
    g = g[0].to(torch.float64)
    if kind == "clip":
        g = g * float(abs(float(a[0].detach())) < 1.0)  # SB3 clips the PPO mean to the Box
    scale = torch.as_tensor(inside / std, dtype=torch.float64)
    return delta_max * g * scale, float(a[0].detach())
