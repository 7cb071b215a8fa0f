"""The residual actor (agents.residual_policy): its residual and the residual's Jacobian
vanish at the operating point for any weights, so its linearization is the linear core's;
away from it the residual is second order and not zero."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.residual_policy import ResidualActor

DIM = 24


def _actor(seed: int = 0) -> ResidualActor:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    return ResidualActor(
        rng.normal(0, 0.1, DIM), rng.normal(0, 1, DIM), b=0.02, hidden=(16, 16), dtype=torch.float64
    )


def test_value_and_jacobian_at_the_operating_point_are_the_cores():
    """float64: the residual at o* is g(o*) - g(o*), exactly 0; its autograd Jacobian is
    J - J to rounding (16 eps |J|); a central difference of the actor at o* equals K to
    h^2 |r'''| (h = 1e-4: about 1e-8) plus rounding eps |a| / h."""
    a = _actor()
    o = a.o_star.clone().requires_grad_(True)
    r = a.residual(o[None])[0]
    assert float(r) == 0.0
    (Jr,) = torch.autograd.grad(r, o)
    assert float(Jr.abs().max()) <= 16 * np.finfo(float).eps * (1 + float(a.K.abs().max()))
    h = 1e-4
    eye = torch.eye(DIM, dtype=torch.float64)
    with torch.no_grad():
        fd = (a(a.o_star + h * eye) - a(a.o_star - h * eye))[:, 0] / (2 * h)
    np.testing.assert_allclose(fd.numpy(), a.K.numpy(), atol=1e-7)
    with torch.no_grad():
        assert float(a(a.o_star[None])[0, 0]) == pytest.approx(float(a.o_star @ a.K + a.b))


def test_the_property_holds_after_a_training_step_and_the_residual_is_not_trivial():
    """A gradient step on a loss away from o* changes the weights of g but not the
    linearization at o*; at |o - o*| = 1 the residual is not zero."""
    a = _actor(1)
    obs = a.o_star + torch.randn(64, DIM, dtype=torch.float64)
    with torch.no_grad():
        r_far = a.residual(obs)
    assert float(r_far.abs().max()) > 1e-3
    opt = torch.optim.SGD(a.g.parameters(), lr=0.1)
    loss = (a(obs)[:, 0] - 1.0).pow(2).mean()
    loss.backward()
    assert all(p.grad is not None and float(p.grad.abs().max()) > 0 for p in a.g.parameters())
    opt.step()
    o = a.o_star.clone().requires_grad_(True)
    (J,) = torch.autograd.grad(a(o[None])[0, 0], o)
    np.testing.assert_allclose(J.numpy(), a.K.numpy(), atol=1e-12)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="one entry per observation entry"):
        ResidualActor([0.1, 0.2], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        ResidualActor([float("nan")], [0.0])
