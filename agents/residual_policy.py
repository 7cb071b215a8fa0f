r"""A nonlinear actor whose linearization at the operating point is a given linear law.

.. math::
    a(o) = K o + b + r(o), \qquad
    r(o) = g(o) - g(o^*) - J_g(o^*)\,(o - o^*),

with ``g`` a small MLP and ``o*`` the observation at the operating point (the lane centre,
Δy = 0). The residual ``r`` and its Jacobian vanish at ``o*`` for *any* weights of ``g``
(``J_g(o*)`` by ``torch.func.jacrev``, differentiable in the weights), so the actor's
linearization at ``o*`` is the core ``K`` exactly and its linear verdicts are the core's:
training may change ``g`` only where the linear audit does not look. Away from ``o*`` the
residual is ``O(|o - o*|^2)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["ResidualActor"]


class ResidualActor(torch.nn.Module):
    """``a(o) = K o + b + r(o)`` (module docstring).

    Parameters
    ----------
    K : sequence of float
        The linear core's gains, one per observation entry (e.g. a direct design's).
    o_star : sequence of float
        The observation at the operating point.
    b : float
        The core's constant term (the action at ``o*`` is ``K o* + b``).
    hidden : sequence of int
        Widths of the residual MLP's hidden layers.
    activation : type of torch.nn.Module
        The MLP's activation (smooth, e.g. ``torch.nn.Tanh``: the residual's Jacobian must
        exist at ``o*``).
    dtype : torch.dtype
    """

    def __init__(
        self,
        K: Sequence[float],
        o_star: Sequence[float],
        b: float = 0.0,
        hidden: Sequence[int] = (64, 64),
        activation: type[torch.nn.Module] = torch.nn.Tanh,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        K_t = torch.as_tensor(K, dtype=dtype).reshape(-1)
        o_t = torch.as_tensor(o_star, dtype=dtype).reshape(-1)
        if K_t.shape != o_t.shape:
            raise ValueError(
                "K and o_star: one entry per observation entry, got "
                f"{tuple(K_t.shape)} and {tuple(o_t.shape)}"
            )
        if not (torch.isfinite(K_t).all() and torch.isfinite(o_t).all()):
            raise ValueError("K and o_star must be finite")
        self.register_buffer("K", K_t)
        self.register_buffer("o_star", o_t)
        self.register_buffer("b", torch.tensor(float(b), dtype=dtype))
        layers: list[torch.nn.Module] = []
        width = len(K_t)
        for h in hidden:
            layers += [torch.nn.Linear(width, h, dtype=dtype), activation()]
            width = h
        # no output bias: r subtracts g(o*), so a constant in g would cancel
        layers.append(torch.nn.Linear(width, 1, bias=False, dtype=dtype))
        self.g = torch.nn.Sequential(*layers)

    def _g1(self, o: torch.Tensor) -> torch.Tensor:
        return self.g(o[None])[0, 0]

    def residual(self, obs: torch.Tensor) -> torch.Tensor:
        """``r(o)`` for a batch ``obs`` (n, dim) -> (n,)."""
        from torch.func import jacrev

        g0 = self._g1(self.o_star)
        J = jacrev(self._g1)(self.o_star)  # (dim,), differentiable in g's weights
        return self.g(obs)[:, 0] - g0 - (obs - self.o_star) @ J

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The action for a batch ``obs`` (n, dim) -> (n, 1)."""
        return (obs @ self.K + self.b + self.residual(obs))[:, None]
