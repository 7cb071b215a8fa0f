r"""Direct design: the best controller of a fixed structure against the audit's verdicts.

No reinforcement learning and no env rollouts: the parameters of a linear law
``delta = K o`` on the observation ``o`` of a :class:`Structure` (the sensors, their past
samples and the past commands, :class:`lanekeep_env.observation.ObservationBuilder`) are
optimized directly, by torch autograd through the loop core of the margin-aware loss
(:class:`agents.loop_loss.LoopModel`: the loop closed around every plant of the grid,
sampled as the env runs). The robust presets' actors have this form: PPO tunes the same
``K``.

Scores
------
For every grid point and every verdict of :data:`studies.audit.VERDICTS` (but ``stable``)
a ratio ``r`` that is at least 1 exactly when the verdict passes (:func:`verdict_ratios`):

=====================  ==============================================================
``H_bound``            bound (17) / ``max |H|``
``peak_dy``            0.15 m / peak ``|dy_S|`` of the nominal step
``bandwidth``          5 Hz / first -3 dB point of ``ddot y_S / ddot y_ref``
``hf_gain``            -3 dB / ``max |ddot y_S / ddot y_ref|`` above 5 Hz (as factors)
``damping``            least damping in the band / the car's ``D_p`` (eq. 22)
``damping_all``        least damping of every pole / ``damping_floor``
``noise_rolloff``      0.5 ``sum |C_disp(w_c)|`` / ``max sum |C_disp|`` over 5-50 Hz
``rolloff_inputs``     the least over the inputs of 0.5 ``|C_i(w_c)|`` / ``max |C_i|``
``phase_margin``       worst PM over the crossovers / 35 deg
``phase_margin_paper`` worst PM / 50 deg
``gain_margin``        the least of GM_up / 6 dB and -GM_down / 6 dB (dB)
``disk_margin``        alpha / 0.5
``steering_peak``      the least of ``delta_max`` / peak ``|delta|`` and the rate limit /
                       peak rate, nominal step
``steering_noise``     the noise limit / RMS steering rate from the env's sensor noise
=====================  ==============================================================

``w_c`` is the first gain crossover. Frequency responses are on the audit's grid (plus
5 Hz), crossovers interpolated log-linearly between grid points; the step responses are a
recursion of the sampled closed loop over ``step_horizon_s``; the noise-driven steering
rate is ``sigma^2 = sum_i sigma_i^2 (1/pi) int_0^pi |(1 - e^{-j theta}) C_i / (dt (1 + L))|^2
d theta`` by the midpoint rule on ``n_uniform`` points N (the integrand is periodic and
analytic out to the closed loop's spectral radius rho, so the relative error is about
``rho^(2N)``: 3e-5 at rho = 0.99, N = 512, the slow mode of an integral action). These
are the audit's definitions evaluated on a grid; the design's result is audited by
:func:`studies.audit.audit_grid`.

The design (:func:`design`) maximizes the least of the scores (:func:`scores`): ``log r``
over the points and the verdicts of one set (:data:`studies.audit.VERDICT_SETS`), and
each point's stability margin ``log((1 - rho) / (1 - rho_max))``, by sequential linear
programming with a trust region (:func:`minimax_slp`) from many random starts, each made
stable first.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import control as ct
import numpy as np

from agents.integral_observation import IntegralObservation
from lanekeep_env.analysis import pole_pair
from lanekeep_env.loop_analysis import AnalysisSettings
from lanekeep_env.loop_checks import SteeringLimits
from lanekeep_env.observation import ObservationBuilder
from lanekeep_env.params import SensorGeometry
from lanekeep_env.requirements import REQUIREMENTS, Requirements

__all__ = [
    "RATIO_NAMES",
    "STRUCTURES",
    "DesignModel",
    "DesignResult",
    "LeastScores",
    "Structure",
    "cma_search",
    "controller_lti",
    "design",
    "minimax_slp",
    "multistart",
    "read_design_laws",
    "scores",
    "spectral_radii",
    "verdict_ratios",
]

#: The verdicts scored (every verdict of the audit but ``stable``, which the penalty
#: enforces), in :data:`studies.audit.VERDICTS` order.
RATIO_NAMES = (
    "H_bound",
    "peak_dy",
    "bandwidth",
    "hf_gain",
    "damping",
    "damping_all",
    "noise_rolloff",
    "rolloff_inputs",
    "phase_margin",
    "phase_margin_paper",
    "gain_margin",
    "disk_margin",
    "steering_peak",
    "steering_noise",
)


@dataclass(frozen=True)
class Structure:
    """A fixed controller structure: ``delta = K o`` on the observation of these signals.

    Attributes
    ----------
    name : str
    observe : tuple of str
        Observed signals (their current and ``history`` past samples).
    history, command_history : int
        Past samples of each signal, past commands.
    delta_max : float
        The scale of the observation's past commands [rad] (0.1, the robust presets', so
        that ``K`` compares with their actors' gains entry by entry).
    dt : float
        Control period [s].
    d_s, d_t : float
        Sensor positions [m].
    description : str
    integrate : tuple of str
        Observed signals whose running integrals the law also reads
        (:class:`agents.integral_observation.IntegralObservation`); none by default.
    """

    name: str
    observe: tuple[str, ...]
    history: int
    command_history: int
    delta_max: float = 0.1
    dt: float = 0.02
    d_s: float = 1.96
    d_t: float = 2.84
    description: str = ""
    integrate: tuple[str, ...] = ()

    def builder(self) -> ObservationBuilder | IntegralObservation:
        b = ObservationBuilder(
            self.observe, self.history, self.command_history, self.delta_max, self.dt
        )
        return IntegralObservation(b, self.integrate) if self.integrate else b

    @property
    def geometry(self) -> SensorGeometry:
        return SensorGeometry(d_s=self.d_s, d_t=self.d_t)

    @property
    def n_params(self) -> int:
        return self.builder().dim


#: The structures ``lanekeep design`` knows.
STRUCTURES: dict[str, Structure] = {
    "linear_actor": Structure(
        "linear_actor",
        ("dy_S", "dy_T", "r", "rho_ref"),
        4,
        4,
        description="the robust presets' linear actor: 5 samples of dy_S, dy_T, r, rho_ref "
        "and 4 past commands (24 gains)",
    ),
    "linear_actor_long": Structure(
        "linear_actor_long",
        ("dy_S", "dy_T", "r", "rho_ref"),
        9,
        6,
        description="the linear actor with 10 samples of each signal and 6 past commands "
        "(46 gains)",
    ),
    "linear_actor_integral": Structure(
        "linear_actor_integral",
        ("dy_S", "dy_T", "r", "rho_ref"),
        9,
        6,
        description="linear_actor_long plus the integral of the displacement dy_S (47 gains)",
        integrate=("dy_S",),
    ),
}


def _audit_grid(dt: float) -> np.ndarray:
    w = AnalysisSettings().omega(dt)
    return np.unique(np.concatenate([w, [2 * math.pi * 5.0]]))


class DesignModel:
    """Everything of the scores that does not depend on ``K``, precomputed.

    Parameters
    ----------
    structure : Structure
    v, mu, actuator_hz : sequences of float
        The grid (default v = 40 m/s, mu 0.5-1, actuator 5 and 10 Hz: the audit's 12
        points).
    requirements : Requirements
    limits : SteeringLimits
        The env's steering limits and noise (default the ``nominal`` scenario's: the law
        runs as an LTI controller, without a clip of its own).
    n_uniform : int
        Midpoints of the noise integral.
    step_horizon_s : float
        Length of the simulated nominal step [s].
    """

    def __init__(
        self,
        structure: Structure,
        v: Sequence[float] = (40.0,),
        mu: Sequence[float] = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
        actuator_hz: Sequence[float] = (5.0, 10.0),
        *,
        requirements: Requirements = REQUIREMENTS,
        limits: SteeringLimits | None = None,
        n_uniform: int = 512,
        step_horizon_s: float = 6.0,
    ) -> None:
        import torch

        from agents.loop_loss import LoopModel, LoopSpec

        self.structure, self.req = structure, requirements
        b = structure.builder()
        self.builder, self.dt = b, structure.dt
        lim = limits or SteeringLimits.from_scenario("nominal")
        self.limits = lim
        spec = LoopSpec(v=tuple(v), mu=tuple(mu), actuator_hz=tuple(actuator_hz))
        omega = _audit_grid(self.dt)
        self.omega = omega
        self.loop = LoopModel(b, structure.geometry, spec, omega=omega)
        theta = (np.arange(n_uniform) + 0.5) * math.pi / n_uniform
        self.noise = LoopModel(b, structure.geometry, spec, omega=theta / self.dt)
        self.theta = torch.as_tensor(theta, dtype=torch.float64)
        self.hf = torch.as_tensor(omega >= 2 * math.pi * requirements.bandwidth_max_hz)
        band = (omega >= 2 * math.pi * 5.0) & (omega <= 2 * math.pi * 50.0)
        self.band = torch.as_tensor(band)
        self.log_omega = torch.as_tensor(np.log(omega), dtype=torch.float64)
        self.sigma = torch.as_tensor(
            [float(lim.noise.get(s, 0.0)) for s in b.signals], dtype=torch.float64
        )
        self.disp = torch.as_tensor([s in ("dy_S", "dy_T") for s in b.signals])
        self.D_p = [pole_pair(pv, pmu)[1] for pv, pmu, _ in spec.points]
        self.points = spec.points
        self.step_samples = max(1, round(step_horizon_s / self.dt))

    @property
    def n_params(self) -> int:
        return self.builder.dim


def _crossings(g, log_w):
    """Indices, fractions and log-frequencies where ``g`` changes sign between grid
    points (linear interpolation)."""
    import torch

    idx = torch.nonzero((g[:-1] * g[1:]) < 0).flatten()
    t = g[idx] / (g[idx] - g[idx + 1])
    return idx, t, log_w[idx] + t * (log_w[idx + 1] - log_w[idx])


def _interp(x, idx, t):
    return x[idx] + t * (x[idx + 1] - x[idx])


def _controller(model_loop, Kc):
    import torch

    Ky = torch.einsum("d,wds->ws", Kc, model_loop.Mo_y)
    Kd = torch.einsum("d,wd->w", Kc, model_loop.Mo_d)
    return Ky / (1.0 - Kd)[:, None]


def verdict_ratios(model: DesignModel, K) -> tuple[Any, Any]:
    """``(ratios, rho)``: the ratios of the module docstring, a (points, len(RATIO_NAMES))
    float64 tensor, and the spectral radius of each point's closed loop (points,), both
    differentiable in ``K`` (torch (dim,) float64, rad per observation unit)."""
    import torch

    from agents.loop_loss import closed_loop_matrix, eig_metrics

    req, lim = model.req, model.limits
    K = K.reshape(1, -1).to(torch.float64)
    Kc = K.to(torch.complex128)[0]
    lp = model.loop
    Cy = _controller(lp, Kc)
    Cu = _controller(model.noise, Kc)
    KC, KD = K @ lp.C_o, K @ lp.D_oy
    dt = model.dt
    rows, rhos, A_all, B_all, Cd_all, Dd_all, Cdy_all, Ddy_all = [], [], [], [], [], [], [], []
    z1 = (1.0 - torch.exp(-1j * model.theta)) / dt
    for i, p in enumerate(lp.plants):
        v, _mu, _hz = p["point"]
        L = -(Cy * p["Pd"]).sum(dim=1)
        onepL = 1.0 + L
        u_r = (Cy * p["Pr"]).sum(dim=1) / onepL
        H = p["dyS_r"] + p["dyS_d"] * u_r
        Ay = torch.abs(p["ayS_r"] + p["ayS_d"] * u_r) / v**2
        r_H = p["bound"] / torch.max(torch.abs(H))
        alpha = 1.0 / torch.max(torch.abs(1.0 / onepL - 0.5))
        # bandwidth: first -3 dB point of ddot y_S / ddot y_ref (DC gain 1)
        lev = 10.0 ** (-3.0 / 20.0)
        below = torch.nonzero(Ay < lev).flatten()
        if len(below) and int(below[0]) > 0:
            j = int(below[0])
            a, b_ = torch.log(Ay[j - 1] / lev), torch.log(Ay[j] / lev)
            lw0, lw1 = model.log_omega[j - 1], model.log_omega[j]
            lw = lw0 + a / (a - b_) * (lw1 - lw0)
            r_bw = 2 * math.pi * req.bandwidth_max_hz / torch.exp(lw)
        else:
            r_bw = torch.tensor(0.0 if not len(below) else 1e3, dtype=torch.float64)
        r_hf = req.hf_gain_max / torch.max(Ay[model.hf])
        # margins over all crossovers
        g = torch.log(torch.abs(L))
        ph = torch.angle(-L)
        idx, t, lwc = _crossings(g, model.log_omega)
        pms = []
        for ii, tt in zip(idx.tolist(), t, strict=True):
            d = ph[ii + 1] - ph[ii]
            if abs(float(d.detach())) > math.pi:
                continue
            pms.append(torch.rad2deg(ph[ii] + tt * d))
        if pms:
            pm = torch.min(torch.stack(pms))
            first = int(torch.argmin(lwc.detach()))
            ic, tc = idx[first], t[first]
        else:
            pm = torch.tensor(-180.0, dtype=torch.float64)
            ic, tc = None, None
        jj, uu, _ = _crossings(L.imag, model.log_omega)
        gms = [
            -(g[a] + u * (g[a + 1] - g[a])) * 20 / math.log(10)
            for a, u in zip(jj.tolist(), uu, strict=True)
            if float(L.real[a].detach()) < 0 and float(L.real[a + 1].detach()) < 0
        ]
        gm_r = [
            x / req.gain_margin_min_db if float(x.detach()) > 0 else -x / req.gain_margin_min_db
            for x in gms
        ]
        r_gm = torch.min(torch.stack(gm_r)) if gm_r else torch.tensor(1e3, dtype=torch.float64)
        # roll-off against the first crossover
        mag = torch.abs(Cy)  # (nw, S)
        if ic is not None:
            at_c = torch.exp(_interp(torch.log(mag + 1e-300), ic, tc))  # (S,)
            hfm = mag[model.band]
            ratio_i = torch.where(
                at_c > 0,
                0.5 * at_c / hfm.max(dim=0).values.clamp_min(1e-300),
                torch.zeros_like(at_c),
            )
            r_roll = torch.min(ratio_i)
            dsum = (mag[:, model.disp]).sum(dim=1)
            dsum_c = at_c[model.disp].sum()
            r_noise_roll = (
                (0.5 * dsum_c / dsum[model.band].max())
                if bool(model.disp.any())
                else torch.tensor(1e3, dtype=torch.float64)
            )
        else:
            r_roll = r_noise_roll = torch.tensor(0.0, dtype=torch.float64)
        # poles
        KDC = KD @ p["Cs"]
        A = closed_loop_matrix(lp, p, KC, KD)
        rho, zeta_band, zeta_all = eig_metrics(A, dt, p["band"])
        rhos.append(rho)
        r_damp = zeta_band / model.D_p[i] if torch.isfinite(zeta_band) else torch.tensor(1e3)
        r_damp_all = zeta_all / req.damping_floor
        # noise-driven steering rate (uniform grid)
        pu = model.noise.plants[i]
        Lu = -(Cu * pu["Pd"]).sum(dim=1)
        G = Cu * (z1 / (1.0 + Lu))[:, None]  # (nu, S): rate per unit noise at each signal
        var = ((torch.abs(G) ** 2).mean(dim=0) * model.sigma**2).sum()
        r_noise = req.noise_rate_rms_max(lim.delta_rate_max) / torch.sqrt(var)
        # step recursion inputs
        KDr = KD @ p["Dr"]
        rho_n = p["rho_nominal"]
        A_all.append(A)
        B_all.append(
            rho_n * torch.cat([p["Br"] + p["Bd"] @ KDr, lp.B_oy @ p["Dr"] + lp.B_od @ KDr], dim=0)
        )
        Cd_all.append(torch.cat([KDC, KC], dim=1))
        Dd_all.append(rho_n * KDr)
        n_k = KC.shape[1]
        Cdy_all.append(torch.cat([p["C_dyS"], torch.zeros((1, n_k), dtype=torch.float64)], dim=1))
        Ddy_all.append(rho_n * p["D_dyS_r"])
        rows.append(
            [
                r_H,
                None,
                r_bw,
                r_hf,
                r_damp,
                r_damp_all,
                r_noise_roll,
                r_roll,
                pm / req.phase_margin_min_deg,
                pm / req.phase_margin_paper_deg,
                r_gm,
                alpha / req.disk_alpha_min,
                None,
                r_noise,
            ]
        )
    # the nominal step, all points at once
    A, B = torch.stack(A_all), torch.stack(B_all)
    Cd, Dd, Cdy = torch.stack(Cd_all), torch.stack(Dd_all), torch.stack(Cdy_all)
    Ddy = torch.as_tensor(Ddy_all, dtype=torch.float64)
    xs = [torch.zeros_like(B)]
    for _ in range(model.step_samples - 1):
        xs.append(A @ xs[-1] + B)
    X = torch.cat(xs, dim=2)  # (points, states, samples)
    d = (Cd @ X)[:, 0, :] + Dd[:, 0, :]
    y = (Cdy @ X)[:, 0, :] + Ddy[:, None]
    peak_dy = torch.abs(y).max(dim=1).values
    peak_d = torch.abs(d).max(dim=1).values
    rate = torch.diff(d, dim=1, prepend=torch.zeros_like(d[:, :1])) / dt
    peak_rate = torch.abs(rate).max(dim=1).values
    r_peak = req.dy_nominal_m / peak_dy
    r_steer = torch.minimum(lim.delta_max / peak_d, lim.delta_rate_max / peak_rate)
    out = []
    for i, row in enumerate(rows):
        row[1], row[12] = r_peak[i], r_steer[i]
        out.append(torch.stack([torch.as_tensor(x, dtype=torch.float64).reshape(()) for x in row]))
    return torch.stack(out), torch.stack(rhos)


def controller_lti(structure: Structure, K: np.ndarray) -> ct.StateSpace:
    """The law ``delta = K o`` as a discrete StateSpace from the raw signals to ``delta``
    (states: the observation's past samples and commands):
    ``A = A_o + B_od K C_o``, ``B = B_oy + B_od K D_oy``, ``C = K C_o``, ``D = K D_oy``."""
    b = structure.builder()
    M = b.linear_map()
    S = len(b.signals)
    K = np.asarray(K, dtype=float).reshape(1, -1)
    A_o, B_oy, B_od = M.A, M.B[:, :S], M.B[:, S:]
    C_o, D_oy = M.C, M.D[:, :S]
    return ct.ss(
        A_o + B_od @ K @ C_o,
        B_oy + B_od @ K @ D_oy,
        K @ C_o,
        K @ D_oy,
        b.dt,
        inputs=list(b.signals),
        outputs=["delta"],
        name=structure.name,
    )


def _start(structure: Structure, rng: np.random.Generator) -> np.ndarray:
    """A random law of the structure, in observation units: a PD on ``dy_S`` (the gain on
    the current sample and a derivative from the last two), a yaw damper, a curvature
    feedforward and a low-pass through the last command, where the structure has them,
    each gain log-uniform over about a decade around values that stabilize the car at
    40 m/s (PD 0.05-0.5 rad/m and 1-20 ms, yaw 0.05-0.5 rad/(rad/s), feedforward
    5-25 rad/(1/m), command feedback 0-0.6), plus noise of 1e-3 on every gain."""
    b = structure.builder()
    K = rng.normal(0.0, 1e-3, b.dim)
    idx = {n: i for i, n in enumerate(b.names)}
    sc = dict(zip(b.names, b.scales, strict=True))

    def put(name: str, rad_per_raw: float) -> None:
        if name in idx:
            K[idx[name]] += rad_per_raw * sc[name]

    kp, kd = 10 ** rng.uniform(-1.3, -0.3), 10 ** rng.uniform(-3.0, -1.7)
    put("dy_S[k]", -kp - kd / structure.dt)
    put("dy_S[k-1]", kd / structure.dt)
    put("r[k]", -(10 ** rng.uniform(-1.3, -0.3)))
    put("rho_ref[k]", 10 ** rng.uniform(0.7, 1.4))
    put("delta[k-1]", rng.uniform(0.0, 0.6))
    return K


@dataclass
class DesignResult:
    """A direct design.

    Attributes
    ----------
    structure : Structure
    set_name : str
        The verdict set the design scored.
    K : ndarray
        The best law's gains [rad per observation unit].
    worst_ratio : float
        Its worst ratio over points and the set's verdicts (>= 1: every verdict passes on
        the design's grid).
    ratios : ndarray (points, len(RATIO_NAMES))
    points : list of (v, mu, actuator_hz)
    starts : list of dict
        Per start: seed, initial and final worst ratio, iterations.
    seed, n_starts, iterations : int
    runtime_s : float
    """

    structure: Structure
    set_name: str
    K: np.ndarray
    worst_ratio: float
    ratios: np.ndarray
    points: list
    starts: list = field(default_factory=list)
    seed: int = 0
    n_starts: int = 0
    iterations: int = 0
    runtime_s: float = 0.0

    def per_verdict(self) -> dict[str, float]:
        """The worst ratio of each verdict over the points."""
        return {n: float(np.min(self.ratios[:, j])) for j, n in enumerate(RATIO_NAMES)}

    def to_json(self) -> dict[str, Any]:
        return {
            "structure": asdict(self.structure),
            "set": self.set_name,
            "K": self.K.tolist(),
            "worst_ratio": self.worst_ratio,
            "per_verdict": self.per_verdict(),
            "points": [list(p) for p in self.points],
            "starts": self.starts,
            "seed": self.seed,
            "n_starts": self.n_starts,
            "iterations": self.iterations,
            "runtime_s": self.runtime_s,
        }


def spectral_radii(model: DesignModel, K):
    """The closed loop's spectral radius at every point (torch, differentiable in ``K``)."""
    import torch

    from agents.loop_loss import closed_loop_matrix, eig_metrics

    lp = model.loop
    K = K.reshape(1, -1).to(torch.float64)
    KC, KD = K @ lp.C_o, K @ lp.D_oy
    return torch.stack(
        [eig_metrics(closed_loop_matrix(lp, p, KC, KD), model.dt, p["band"])[0] for p in lp.plants]
    )


def scores(model: DesignModel, K, cols: Sequence[int], rho_max: float = 0.999):
    """The scores the design maximizes the least of (torch, differentiable in ``K``):
    ``log r`` of the ratios ``cols`` (indices into :data:`RATIO_NAMES`) at every point,
    continued linearly below 0.01, then ``log((1 - rho) / (1 - rho_max))`` of each point's
    spectral radius (>= 0 iff rho <= rho_max), likewise continued."""
    import torch

    ratios, rho = verdict_ratios(model, K)
    r = ratios[:, cols].clamp(max=1e3).flatten()
    r0 = 0.01
    s = torch.where(r > r0, torch.log(r.clamp(min=r0)), math.log(r0) + (r - r0) / r0)
    return torch.cat([s, _stability_score(rho, rho_max)])


def _stability_score(rho, rho_max: float):
    import torch

    m = (1.0 - rho) / (1.0 - rho_max)
    return torch.where(m > 0.01, torch.log(m.clamp(min=0.01)), math.log(0.01) + (m - 0.01) / 0.01)


def _values_and_jacobian(fun, K: np.ndarray, grad: bool, band: float, max_rows: int):
    """The scores at ``K`` and, if ``grad``, the autograd Jacobian of the rows within
    ``band`` of the least score (at most ``max_rows`` of them, the least first): the rows
    that can bind within a trust-region step. Returns ``(s, rows, J)``."""
    import torch

    Kt = torch.tensor(K, dtype=torch.float64, requires_grad=grad)
    s = fun(Kt)
    sv = s.detach().numpy()
    if not grad:
        return sv, None, None
    order = np.argsort(sv)
    rows = order[: max(1, min(max_rows, int(np.sum(sv <= sv.min() + band))))]
    eye = torch.eye(len(sv), dtype=torch.float64)[torch.as_tensor(rows)]
    (J,) = torch.autograd.grad(s, Kt, grad_outputs=eye, is_grads_batched=True)
    return sv, rows, J.numpy()


def minimax_slp(
    fun,
    K0: np.ndarray,
    *,
    iterations: int = 60,
    radius: float = 0.1,
    stop: float | None = None,
    min_radius: float = 1e-5,
    band: float = 0.3,
    max_rows: int = 40,
    constraints=None,
    feas_tol: float = 1e-6,
):
    """Maximize ``min_i s_i(K)`` by sequential linear programming with a trust region,
    optionally subject to ``c_j(K) >= 0`` (``constraints``, a function like ``fun``).

    Each iteration linearizes the scores within ``band`` of the least one (at most
    ``max_rows``; autograd Jacobian), ``s_i + J_i d``, and every constraint, and solves
    the LP ``max t`` s.t. ``s_i + J_i d >= t``, ``c_j + G_j d >= 0``,
    ``|d_j| <= radius max(|K_j|, 0.005)`` (``scipy.optimize.linprog``, HiGHS). While a
    constraint is violated, or if that LP is infeasible, the step instead maximizes the
    least constraint (phase one), keeping the linearized scores at or above their least
    value where it can. A step is taken if it improves what its LP maximized by
    at least a tenth of the predicted gain without violating a satisfied constraint by more
    than ``feas_tol`` (the curvature of a constraint makes a step along its boundary
    overshoot it by the square of the step; then the radius grows by 1.5, to at most 1),
    else the radius halves. Stops after
    ``iterations``, below ``min_radius``, or once the minimum reaches ``stop`` with the
    constraints met. Returns ``(K, min s, iterations used)``; with ``constraints``, the
    minimum is ``-inf`` if they are not met."""
    from scipy.optimize import linprog

    def evaluate(K, grad):
        s, rows, J = _values_and_jacobian(fun, K, grad, band, max_rows)
        if constraints is None:
            return s, rows, J, np.zeros(0), None
        c, _, G = _values_and_jacobian(constraints, K, grad, np.inf, 10**6)
        return s, rows, J, c, G

    K = np.asarray(K0, dtype=float).copy()
    s, rows, J, c, G = evaluate(K, True)
    used = 0
    n = len(K)
    keep_scores = True
    for _ in range(iterations):
        feasible = bool(np.all(c >= -feas_tol))
        if stop is not None and feasible and s.min() >= stop:
            break
        used += 1
        scale = np.maximum(np.abs(K), 0.005)
        bounds = [(-radius * x, radius * x) for x in scale] + [(None, None)]
        cost = np.zeros(n + 1)
        cost[-1] = -1.0
        res = None
        if feasible:
            A = np.hstack([-J, np.ones((len(rows), 1))])
            b = s[rows]
            if len(c):
                A = np.vstack([A, np.hstack([-G, np.zeros((len(c), 1))])])
                b = np.concatenate([b, c])
            res = linprog(cost, A_ub=A, b_ub=b, bounds=bounds, method="highs")
            phase_one = res.status != 0
        else:
            phase_one = True
        if phase_one:
            # raise the least constraint, keeping the linearized scores at least at their
            # present least value (dropped if that cannot be done, or after a rejected step)
            A1 = np.hstack([-G, np.ones((len(c), 1))])
            res = None
            if keep_scores:
                keep = np.hstack([-J, np.zeros((len(rows), 1))])
                res = linprog(
                    cost,
                    A_ub=np.vstack([A1, keep]),
                    b_ub=np.concatenate([c, s[rows] - s.min()]),
                    bounds=bounds,
                    method="highs",
                )
            if res is None or res.status != 0:
                res = linprog(cost, A_ub=A1, b_ub=c, bounds=bounds, method="highs")
        if res.status != 0:
            radius *= 0.5
        else:
            d = res.x[:n]
            s_new, _, _, c_new, _ = evaluate(K + d, False)
            if phase_one:
                gain, predicted = c_new.min() - c.min(), res.x[-1] - c.min()
                ok = gain > 0 and gain >= 0.1 * predicted
            else:
                gain, predicted = s_new.min() - s.min(), res.x[-1] - s.min()
                ok = gain > 0 and gain >= 0.1 * predicted and bool(np.all(c_new >= -feas_tol))
            if ok and np.isfinite(s_new).all():
                K = K + d
                s, rows, J, c, G = evaluate(K, True)
                radius = min(radius * 1.5, 1.0)
                keep_scores = True
            else:
                radius *= 0.5
                keep_scores = not phase_one
        if radius < min_radius:
            break
    best = float(s.min()) if np.all(c >= -feas_tol) else -math.inf
    return K, best, used


def _stable_start(
    model: DesignModel, rng: np.random.Generator, rho_max: float = 0.99, tries: int = 5
) -> np.ndarray:
    """A random law (:func:`_start`) made stable at every point: the spectral radii pushed
    below ``rho_max`` by :func:`minimax_slp` (phase one, as in the simplex method); up to
    ``tries`` draws."""
    for _ in range(tries):
        K0 = _start(model.structure, rng)
        K, best, _ = minimax_slp(
            lambda K: _stability_score(spectral_radii(model, K), rho_max),
            K0,
            iterations=80,
            stop=0.0,
        )
        if best >= 0.0:
            return K
    raise RuntimeError(
        f"no start of the structure {model.structure.name} could be stabilized in {tries} draws"
    )


def _worst(model: DesignModel, K: np.ndarray, cols: Sequence[int]) -> float:
    """The worst ratio of the verdicts ``cols`` over the points; 0 if a point is unstable."""
    import torch

    ratios, rho = verdict_ratios(model, torch.as_tensor(K, dtype=torch.float64))
    if float(rho.max()) >= 1.0:
        return 0.0
    return float(ratios[:, cols].min())


def multistart(
    fun,
    inits: Sequence[np.ndarray],
    *,
    iterations: int,
    constraints=None,
    screen: int | None = None,
    keep: int = 4,
    on_run: Callable[[int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """:func:`minimax_slp` of ``fun`` (subject to ``constraints``) from every law of
    ``inits``. With ``screen``, every start first runs ``screen`` steps, and only the
    ``keep`` best go on for the rest of the ``iterations``: with many starts, most of the
    time goes to the promising ones. Returns per start ``{"K", "value", "iterations",
    "continued"}`` (``value`` the least score, ``-inf`` if the constraints are not met);
    ``on_run(i, result)`` after each run of start ``i``."""
    first = iterations if screen is None else min(screen, iterations)
    out = []
    for i, K0 in enumerate(inits):
        K, val, used = minimax_slp(fun, K0, iterations=first, constraints=constraints)
        out.append({"K": K, "value": val, "iterations": used, "continued": False})
        if on_run is not None:
            on_run(i, out[-1])
    if screen is not None and first < iterations:
        for i in sorted(range(len(out)), key=lambda i: -out[i]["value"])[:keep]:
            K, val, used = minimax_slp(
                fun, out[i]["K"], iterations=iterations - first, constraints=constraints
            )
            out[i] = {
                "K": K,
                "value": val,
                "iterations": out[i]["iterations"] + used,
                "continued": True,
            }
            if on_run is not None:
                on_run(i, out[i])
    return out


class LeastScores:
    """The least score (:func:`scores`) of many laws at once, in this process or in a pool
    of ``workers`` processes (each with its own copy of the model, one torch thread); the
    order of the results is that of the laws, so a search is the same for any number of
    workers. Use as a context manager (the pool is shut down on exit)."""

    def __init__(
        self, model: DesignModel, cols: Sequence[int], rho_max: float, workers: int = 1
    ) -> None:
        self.args = (model, list(cols), rho_max)
        self.pool = None
        if workers > 1:  # spawned, not forked: the parent's torch and BLAS threads stay out
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self.pool = ProcessPoolExecutor(
                workers,
                multiprocessing.get_context("spawn"),
                initializer=_pool_init,
                initargs=self.args,
            )

    def __call__(self, X: Sequence[np.ndarray]) -> list[float]:
        if self.pool is None:
            return [_least_score(*self.args, x) for x in X]
        return list(self.pool.map(_pool_least_score, X))

    def __enter__(self) -> LeastScores:
        return self

    def __exit__(self, *exc) -> None:
        if self.pool is not None:
            self.pool.shutdown()


def _least_score(model: DesignModel, cols: Sequence[int], rho_max: float, x) -> float:
    import torch

    with torch.no_grad():
        v = float(scores(model, torch.as_tensor(np.asarray(x, dtype=float)), cols, rho_max).min())
    return v if math.isfinite(v) else -1e6


#: A pool worker's model, columns and rho_max (set once by :func:`_pool_init`).
_POOL_STATE: dict[str, Any] = {}


def _pool_init(model: DesignModel, cols: list[int], rho_max: float) -> None:
    import torch

    torch.set_num_threads(1)
    _POOL_STATE["args"] = (model, cols, rho_max)


def _pool_least_score(x) -> float:
    return _least_score(*_POOL_STATE["args"], x)


#: CMA-ES's spread around a law that is already good (a restart, a given start), relative
#: to ``max(|K_j|, 0.01) / 2`` per gain.
RESTART_SIGMA = 0.3


def cma_search(
    least: Callable[[list[np.ndarray]], list[float]],
    K0: np.ndarray,
    *,
    seed: int,
    popsize: int = 16,
    fevals: int = 8000,
    sigma: float = 1.0,
    restarts: int = 0,
    restart_sigma: float = RESTART_SIGMA,
    report: Callable[[int, float], None] | None = None,
) -> tuple[np.ndarray, float, int]:
    """Maximize the least score of a law (``least``: a batch of laws -> their least
    scores, e.g. :class:`LeastScores`) by CMA-ES (``cma``, pycma) from ``K0``, each gain's
    initial spread ``sigma * max(|K0_j|, 0.01) / 2``, ``popsize`` laws per generation, at
    most ``fevals`` evaluations per run; then ``restarts`` more runs, each from the best law
    so far with the spread ``restart_sigma`` (a fresh covariance: the search widens again
    around the best law). The least score is a nonsmooth function of ``K`` (a minimum over
    points, verdicts, crossovers and grid frequencies), where a search that needs no
    gradient goes on after the trust region of :func:`minimax_slp` has collapsed at a
    kink. ``report(evaluations, best least score)`` after every generation. Returns
    ``(K, least score, evaluations)``; ``K0`` itself is the result if no law of the search
    is better."""
    import cma

    best_K = np.asarray(K0, dtype=float)
    best_v, used = least([best_K])[0], 1  # the start competes: never return a worse law
    for run in range(restarts + 1):
        x0 = best_K
        es = cma.CMAEvolutionStrategy(
            x0,
            sigma if run == 0 else restart_sigma,
            {
                "CMA_stds": np.maximum(np.abs(x0), 0.01) * 0.5,
                "popsize": popsize,
                "seed": seed + run,
                "maxfevals": fevals,
                "verbose": -9,
                "tolfun": 1e-7,
            },
        )
        while not es.stop():
            X = es.ask()
            es.tell(X, [-v for v in least(X)])
            if report is not None:
                report(used + int(es.result.evaluations), max(best_v, -float(es.result.fbest)))
        used += int(es.result.evaluations)
        if -float(es.result.fbest) > best_v:
            best_K, best_v = np.asarray(es.result.xbest, dtype=float), -float(es.result.fbest)
    return best_K, best_v, used


def read_design_laws(paths: str) -> dict[str, list[list[float]]]:
    """The laws of the LTI files that ``lanekeep design`` wrote (``paths``: comma-separated),
    by structure name: ``{structure: [K, ...]}``."""
    import json

    out: dict[str, list[list[float]]] = {}
    for path in (x.strip() for x in paths.split(",") if x.strip()):
        try:
            with open(path) as f:
                d = json.load(f)["provenance"]["design"]
            out.setdefault(d["structure"]["name"], []).append([float(k) for k in d["K"]])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(
                f"--init {path}: not an LTI file of `lanekeep design` ({type(exc).__name__}: {exc})"
            ) from None
    return out


def design(
    structure: Structure | str = "linear_actor",
    set_name: str = "paper",
    *,
    starts: int = 8,
    iterations: int = 150,
    seed: int = 0,
    rho_max: float = 0.999,
    model: DesignModel | None = None,
    without: Sequence[str] = (),
    screen: int | None = None,
    keep: int = 4,
    method: str = "slp",
    popsize: int = 16,
    fevals: int = 8000,
    restarts: int = 0,
    workers: int = 1,
    init: Sequence[np.ndarray] = (),
    progress: Callable[[int, int, float], None] | None = None,
    cma_progress: Callable[[int, int, float], None] | None = None,
) -> DesignResult:
    """The best law of ``structure`` for the verdict set ``set_name``: from each of
    ``starts`` random starts (:func:`_start`, drawn from ``numpy.random.default_rng(seed)``,
    stabilized by :func:`_stable_start`), :func:`minimax_slp` of the worst ratio over the
    points and the set's verdicts (``log r``) and of each point's stability margin
    ``rho <= rho_max``, at most ``iterations`` steps; with ``screen``, each start runs that
    many steps first and the ``keep`` best go on (:func:`multistart`);
    ``progress(run, runs, best)`` after each run of a start. ``without``: verdicts of the set
    left out (to find which ones bind). ``method="cma"``: each start is first searched by
    :func:`cma_search` (``popsize``, ``fevals``, ``restarts``, its seed drawn from the same
    generator; each generation's laws scored on ``workers`` processes), then refined by
    :func:`minimax_slp`. ``init``: laws (gains) that are starts too, before the random
    ones (``starts`` may then be 0); CMA-ES searches near them (:data:`RESTART_SIGMA`).
    ``cma_progress(start, evaluations, best)`` after every CMA-ES generation (``best``: the
    exponential of the best least score, the worst ratio where a verdict binds)."""
    from studies.audit import VERDICT_SETS

    st = STRUCTURES[structure] if isinstance(structure, str) else structure
    if set_name not in VERDICT_SETS:
        raise ValueError(f"set_name must be one of {list(VERDICT_SETS)}, got {set_name!r}")
    if method not in ("slp", "cma"):
        raise ValueError(f"method must be 'slp' or 'cma', got {method!r}")
    checks = [
        ("starts", starts, 0 if len(init) else 1),
        ("iterations", iterations, 1),
        ("seed", seed, 0),
        ("keep", keep, 1),
        ("popsize", popsize, 2),
        ("fevals", fevals, 1),
        ("workers", workers, 1),
        ("restarts", restarts, 0),
    ]
    checks += [("screen", screen, 1)] if screen is not None else []
    for name, x, lo in checks:
        if isinstance(x, bool) or not isinstance(x, int) or x < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {x!r}")
    bad = [n for n in without if n not in VERDICT_SETS[set_name]]
    if bad:
        raise ValueError(f"without: {bad} not in the set {set_name!r}: {VERDICT_SETS[set_name]}")
    names = [n for n in VERDICT_SETS[set_name] if n != "stable" and n not in without]
    cols = [RATIO_NAMES.index(n) for n in names]
    model = model or DesignModel(st)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    best = None
    log = []
    inits = [np.asarray(k, dtype=float).copy() for k in init]
    if any(k.shape != (model.n_params,) for k in inits):
        raise ValueError(f"init: laws of {model.n_params} gains (structure {st.name}) required")
    inits += [_stable_start(model, rng) for _ in range(starts)]
    initial, searched = [_worst(model, k, cols) for k in inits], []
    starts = len(inits)
    if method == "cma":  # the global search first; the SLP runs below refine its results
        seeds = [int(x) for x in rng.integers(0, 2**31 - 1, size=starts)]
        with LeastScores(model, cols, rho_max, workers) as least:
            for i, K0 in enumerate(inits):

                def report(n: int, v: float, i: int = i) -> None:
                    if cma_progress is not None:
                        cma_progress(i + 1, n, math.exp(v))

                K, val, n_ev = cma_search(
                    least,
                    K0,
                    sigma=RESTART_SIGMA if i < len(init) else 1.0,  # near a given law
                    seed=seeds[i],
                    popsize=popsize,
                    fevals=fevals,
                    restarts=restarts,
                    report=report,
                )
                inits[i] = K
                searched.append(
                    {
                        "cma_seed": seeds[i],
                        "cma_evaluations": n_ev,
                        "cma_score": val,
                        "cma_worst_ratio": _worst(model, K, cols),
                    }
                )
                if progress is not None:
                    progress(i + 1, starts, max(x["cma_worst_ratio"] for x in searched))
    worst = [-math.inf] * starts
    runs = [0]

    def on_run(i: int, res: dict[str, Any]) -> None:
        worst[i] = _worst(model, res["K"], cols)
        runs[0] += 1
        if progress is not None:
            progress(runs[0], starts + (min(keep, starts) if screen else 0), max(worst))

    results = multistart(
        lambda K: scores(model, K, cols, rho_max),
        inits,
        iterations=iterations,
        screen=screen,
        keep=keep,
        on_run=on_run,
    )
    for i, (res, w0) in enumerate(zip(results, initial, strict=True)):
        w = worst[i]
        log.append(
            {
                "start": i,
                "initial_worst_ratio": w0,
                "final_worst_ratio": w,
                "iterations": res["iterations"],
                "continued": res["continued"],
                "final_score": res["value"],
                **(searched[i] if searched else {}),
            }
        )
        if best is None or w > best[1]:
            best = (res["K"], w)
    import torch

    ratios, _ = verdict_ratios(model, torch.as_tensor(best[0]))
    return DesignResult(
        st,
        set_name,
        best[0],
        best[1],
        ratios.detach().numpy(),
        list(model.points),
        log,
        seed,
        starts,
        iterations,
        time.perf_counter() - t0,
    )
