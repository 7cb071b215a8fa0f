"""The differentiable loop loss (agents/loop_loss.py) against the python-control audit,
finite differences and a classical controller."""

from __future__ import annotations

import copy
import math

import control as ct
import numpy as np
import pytest
import torch
from known_policies import reference_policy

from agents.linearize import operating_observation
from agents.loop_loss import (
    LoopModel,
    LoopSpec,
    actor_forward,
    loop_metrics,
    loop_penalty,
    policy_gain,
)
from lanekeep_env.controller import LTIController
from lanekeep_env.params import SensorGeometry
from studies.audit import audit_point

V = 40.0
#: PD on dy_S (history 1) with curvature feedforward, in observation units (see
#: tests/test_linearize.py): stable at v = 40 m/s over mu 0.5-1, 5-10 Hz.
W_PD = {"dy_S[k]": -0.5078125, "dy_S[k-1]": 0.5, "rho_ref[k]": 0.09375}
ENV_PD = {"observe": ["dy_S", "v", "rho_ref"], "history": 1, "command_history": 1}
SPEC = LoopSpec(v=(V,), mu=(0.5, 0.75, 1.0), actuator_hz=(5.0, 10.0), n_omega=3000)


def _gain(policy) -> np.ndarray:
    fn, kind = actor_forward(policy.model, "ppo")
    o = operating_observation(policy, V)
    K, _ = policy_gain(
        fn,
        kind,
        o,
        policy.obs_mean,
        policy.obs_var,
        policy.clip_obs,
        policy.epsilon,
        policy.delta_max,
    )
    return K


def _model(policy) -> LoopModel:
    return LoopModel(policy.builder, SensorGeometry(d_s=policy.d_s, d_t=policy.d_t), SPEC)


def _as_audit(m) -> dict[str, float]:
    f = lambda x: float(x.detach())  # noqa: E731
    return {
        "disk_margin_alpha": f(m["disk_alpha"]),
        "phase_margin_deg": f(m["phase_margin_deg"]),
        "gain_margin_db": 20 * math.log10(f(m["gain_margin_up"])),
        "gain_margin_lower_db": (
            20 * math.log10(f(m["gain_margin_down"])) if f(m["gain_margin_down"]) > 0 else -math.inf
        ),
        "min_damping": f(m["min_damping"]),
        "H_ratio": f(m["H_ratio"]),
    }


def _audit_values(p) -> dict[str, float]:
    return {
        "disk_margin_alpha": p.disk_margin_alpha,
        "phase_margin_deg": p.phase_margin_deg,
        "gain_margin_db": p.gain_margin_db,
        "gain_margin_lower_db": p.gain_margin_lower_db,
        "min_damping": p.min_damping,
        "H_ratio": p.H_inf / p.H_bound,
    }


def _central_difference(loss, param, idx, h: float = 1e-6) -> float:
    """``d loss / d param[idx]`` by central differences (the weight restored)."""
    x0 = float(param.data[idx])
    param.data[idx] = x0 + h
    up = float(loss().detach())
    param.data[idx] = x0 - h
    down = float(loss().detach())
    param.data[idx] = x0
    return (up - down) / (2 * h)


@pytest.fixture(scope="module")
def tanh_pd():
    """The PD law behind a tanh unit: a nonlinear network whose Jacobian at o* is known."""
    return reference_policy(W_PD, saturation=0.05, env=ENV_PD)


def _known_pd(policy) -> LTIController:
    """The same law as a classical discrete LTIController (its gains from the weights)."""
    b = policy.builder
    w = policy.model.policy.action_net.weight.detach().double().numpy()[0]
    g = {nm: policy.delta_max * w[i] / b.scales[i] for i, nm in enumerate(b.names)}
    K = ct.ss([[0.0]], [[1.0, 0.0]], [[g["dy_S[k-1]"]]], [[g["dy_S[k]"], g["rho_ref[k]"]]], 0.02)
    return LTIController("pd_reference", ("dy_S", "rho_ref"), lambda v: K)


def test_loss_metrics_equal_the_audit(tanh_pd):
    """At every training plant: the loss's margins, damping and ||H|| equal the audit of the
    same policy's linearization (python-control, lanekeep audit) within 1 %."""
    from agents.policy import LearnedController

    ctrl = LearnedController.__new__(LearnedController)
    ctrl.policy, ctrl.name, ctrl.inputs = tanh_pd, "tanh_pd", tuple(tanh_pd.builder.signals)
    ctrl._lti_cache = {}
    ms = loop_metrics(_model(tanh_pd), _gain(tanh_pd))
    assert len(ms) == len(SPEC.points)
    for m in ms:
        p = audit_point(ctrl, *m["point"], geometry=SensorGeometry(d_s=tanh_pd.d_s))
        assert p.stable and m["stable"]
        got, want = _as_audit(m), _audit_values(p)
        for key, x in want.items():
            if math.isinf(x):
                assert math.isinf(got[key]), key
            else:
                assert got[key] == pytest.approx(x, rel=0.01), (m["point"], key)


def test_exactly_linear_policy_loss_equals_the_classical_controllers_audit():
    pol = reference_policy(W_PD, env=ENV_PD)
    pd = _known_pd(pol)
    ms = loop_metrics(_model(pol), _gain(pol))
    loss, _ = loop_penalty(ms, SPEC)
    rebuilt = []
    for m in ms:
        p = audit_point(pd, *m["point"])
        got, want = _as_audit(m), _audit_values(p)
        for key, x in want.items():
            if math.isfinite(x):
                assert got[key] == pytest.approx(x, rel=0.01), (m["point"], key)
        rebuilt.append(
            {
                "point": m["point"],
                "stable": p.stable,
                "spectral_radius": m["spectral_radius"].detach(),
                "disk_alpha": torch.tensor(p.disk_margin_alpha),
                "phase_margin_deg": torch.tensor(p.phase_margin_deg),
                "gain_margin_up": torch.tensor(10 ** (p.gain_margin_db / 20)),
                "gain_margin_down": torch.tensor(10 ** (p.gain_margin_lower_db / 20)),
                "min_damping": torch.tensor(p.min_damping),
                "H_ratio": torch.tensor(p.H_inf / p.H_bound),
            }
        )
    from_audit, _ = loop_penalty(rebuilt, SPEC)
    assert float(from_audit) > 0  # the targets are above this law: the penalty is active
    assert float(loss.detach()) == pytest.approx(float(from_audit), rel=0.01)


def _rounding_noise(loss, param, idx, g: float, n: int = 7, step: float = 1e-12) -> float:
    """Peak-to-peak spread of ``loss`` over ``n`` weights ``step`` apart around
    ``param[idx]``, its linear part ``g * step`` removed: the loss's own rounding error (the
    conditioning of its eigenvalues and frequency responses times float64 epsilon)."""
    x0 = float(param.data[idx])
    vals = []
    for k in range(-(n // 2), n // 2 + 1):
        param.data[idx] = x0 + k * step
        vals.append(float(loss().detach()) - g * k * step)
    param.data[idx] = x0
    return float(np.ptp(vals))


def _fd_with_tolerance(loss, param, idx, g: float, h: float = 1e-6) -> tuple[float, float]:
    """A central difference of ``loss`` in ``param[idx]`` and the error it can have: the
    rounding ``noise / h`` (:func:`_rounding_noise`) plus the discretization error by step
    halving, ``max |fd(h) - fd(h/2)|, |fd(h) - fd(2h)|``."""
    fd = _central_difference(loss, param, idx, h)
    halving = max(abs(fd - _central_difference(loss, param, idx, s)) for s in (h / 2, 2 * h))
    return fd, _rounding_noise(loss, param, idx, g) / h + halving


def test_loss_gradient_equals_finite_differences(tanh_pd):
    """d loss / d weight by autograd against central differences (float64 copy).

    Tolerance, derived per weight: a central difference of step h is off by at most
    ``noise / h`` from rounding (``noise``: the loss's measured rounding spread, about
    1e-7 on a loss of ~400, i.e. 1e6 float64 epsilons) plus its discretization error,
    estimated by step halving as ``max |fd(h) - fd(h/2)|, |fd(h) - fd(2h)|``: the loss is
    only piecewise smooth at this scale (the interpolated crossings kink where they pass a
    grid point), which the halving estimate measures (about 1e-5 relative for the action
    weight, below 1e-6 for the others)."""
    pol = copy.copy(tanh_pd)
    model = copy.deepcopy(tanh_pd.model)
    model.policy.double()
    for param in model.policy.parameters():
        param.requires_grad_(True)
    lm = _model(pol)
    o = operating_observation(pol, V)
    fn, kind = actor_forward(model, "ppo")

    def loss() -> torch.Tensor:
        K, _ = policy_gain(
            fn,
            kind,
            o,
            pol.obs_mean,
            pol.obs_var,
            pol.clip_obs,
            pol.epsilon,
            pol.delta_max,
            dtype=torch.float64,
        )
        return loop_penalty(loop_metrics(lm, K), SPEC)[0]

    W = model.policy.mlp_extractor.policy_net[0].weight
    A = model.policy.action_net.weight
    model.policy.zero_grad()
    loss().backward()
    names = pol.builder.names
    checks = [(W, (0, names.index(n))) for n in ("dy_S[k]", "dy_S[k-1]", "delta[k-1]")]
    checks.append((A, (0, 0)))
    for param, idx in checks:
        g = float(param.grad[idx])
        fd, tol = _fd_with_tolerance(loss, param, idx, g)
        assert abs(fd) > 1e-6  # the weight matters
        assert abs(g - fd) <= tol, (idx, g, fd, tol)
        assert tol < 0.01 * abs(g), (idx, tol)  # it resolves each gradient to 1 %


@pytest.mark.parametrize("bias", [0.0, 0.2])
def test_step_action_equals_the_forced_response_of_the_linear_loop(bias):
    """``step_action`` (a torch recursion in the loss) against python-control's
    ``forced_response`` of the linearization's closed loop (:func:`agents.validity.
    linear_step_response`), the trim added: at every plant within 1e-6."""
    from agents.linearize import linearize
    from agents.validity import linear_step_response
    from lanekeep_env.requirements import REQUIREMENTS

    pol = reference_policy(W_PD, bias=bias, env=ENV_PD)
    fn, kind = actor_forward(pol.model, "ppo")
    K, a_star = policy_gain(
        fn,
        kind,
        operating_observation(pol, V),
        pol.obs_mean,
        pol.obs_var,
        pol.clip_obs,
        pol.epsilon,
        pol.delta_max,
    )
    assert a_star == pytest.approx(bias, abs=1e-7)
    ms = loop_metrics(_model(pol), K, a_star)
    lin = linearize(pol, V)
    for m in ms:
        _, mu, hz = m["point"]
        r = linear_step_response(
            lin,
            REQUIREMENTS.rho_ref_max(V),
            mu=mu,
            bandwidth_hz=hz,
            step_time=lin.dt,
            duration=SPEC.step_horizon_s + lin.dt,
        )
        want = np.max(np.abs(a_star + r["delta"][1:] / pol.delta_max))
        assert want > abs(a_star) + 1e-3  # the step moves the action
        assert float(m["step_action"].detach()) == pytest.approx(want, rel=1e-6), m["point"]


def test_step_action_penalty_and_its_gradient():
    """The ``step_action`` term: the squared relative excess over ``step_action_max``,
    summed over the points; its gradient against central differences (float64)."""
    pol = reference_policy(W_PD, env=ENV_PD)
    model = copy.deepcopy(pol.model)
    model.policy.double()
    fn, kind = actor_forward(model, "ppo")
    o = operating_observation(pol, V)
    lm = _model(pol)
    zero = {k: 0.0 for k in ("stability", "disk", "damping", "H", "phase", "gain")}
    peaks = [float(m["step_action"].detach()) for m in loop_metrics(lm, _gain(pol))]
    amax = 0.5 * min(peaks)  # every point above the target
    spec = LoopSpec(
        v=(V,),
        mu=SPEC.mu,
        actuator_hz=SPEC.actuator_hz,
        n_omega=SPEC.n_omega,
        weights={**zero, "step_action": 1.0},
        targets={"step_action_max": amax},
    )

    def loss() -> torch.Tensor:
        K, a = policy_gain(
            fn,
            kind,
            o,
            pol.obs_mean,
            pol.obs_var,
            pol.clip_obs,
            pol.epsilon,
            pol.delta_max,
            dtype=torch.float64,
        )
        return loop_penalty(loop_metrics(lm, K, a), spec)[0]

    got = loss()
    want = sum(((x - amax) / amax) ** 2 for x in peaks)
    assert float(got.detach()) == pytest.approx(want, rel=1e-5)
    model.policy.zero_grad()
    got.backward()
    w = model.policy.action_net.weight
    idx = (0, pol.builder.names.index("rho_ref[k]"))
    g = float(w.grad[idx])
    fd, tol = _fd_with_tolerance(loss, w, idx, g)  # tolerance derived as in the test above
    assert abs(fd) > 1e-3
    assert abs(g - fd) <= tol and tol < 0.01 * abs(g), (g, fd, tol)
    skipped = loop_metrics(lm, _gain(pol), step_action=False)  # as the loss with weight 0
    assert all("step_action" not in m for m in skipped)
    assert float(loop_penalty(skipped, SPEC)[0].detach()) == pytest.approx(
        float(loop_penalty(loop_metrics(lm, _gain(pol)), SPEC)[0].detach()), rel=1e-12
    )
    with pytest.raises(ValueError, match="step_action_max"):
        LoopSpec(targets={"step_action_max": 0.0})


def test_spec_validation():
    with pytest.raises(ValueError, match="unknown key"):
        LoopSpec.from_dict({"nope": 1})
    with pytest.raises(ValueError, match=r"loop\.targets"):
        LoopSpec.from_dict({"targets": {"alpha": 0.5}})
    with pytest.raises(ValueError, match="rho_max"):
        LoopSpec.from_dict({"targets": {"rho_max": 1.2}})
    with pytest.raises(ValueError, match="mu"):
        LoopSpec.from_dict({"mu": [1.5]})
    with pytest.raises(ValueError, match=r"loop\.steps"):
        LoopSpec.from_dict({"steps": -1})
    d = LoopSpec.from_dict({"mu": 0.5, "targets": {"alpha_min": 0.7}}).to_dict()
    assert d["mu"] == [0.5] and d["targets"]["alpha_min"] == 0.7
    assert d["targets"]["zeta_min"] == LoopSpec().targets["zeta_min"]  # defaults kept
