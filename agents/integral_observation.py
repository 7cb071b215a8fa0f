r"""An observation with integral action: the shift register of
:class:`lanekeep_env.observation.ObservationBuilder` plus running integrals of some signals.

For each integrated signal ``s`` the observation gains one entry

.. math:: I_{s,k} = \frac{dt}{\sigma_I} \sum_{i=0}^{k} (s_i - c_s),

the integral of the displacement error by the rectangle rule up to the current sample,
in units of ``sigma_I`` = the signal's scale times 1 s (``c_s`` the signal's offset, 0
for the displacement sensors). A linear law ``delta = K o`` on this observation is a
PID-type law with a controller pole at ``z = 1``. The env's own observation has no such
entry: a law of this structure runs in the env as the LTI controller it is
(:func:`agents.direct_design.controller_lti`, an LTI file), not as a policy on the env's
observation.
"""

from __future__ import annotations

from collections.abc import Sequence

import control as ct
import numpy as np

from lanekeep_env import signals as _signals
from lanekeep_env.observation import ObservationBuilder

__all__ = ["IntegralObservation"]


class IntegralObservation:
    """The observation of ``base`` with the running integrals of ``integrate`` appended.

    Parameters
    ----------
    base : ObservationBuilder
    integrate : sequence of str
        Signals of ``base`` to integrate (each once).

    Attributes
    ----------
    signals, history, command_history, delta_max, dt
        Those of ``base``.
    dim : int
        ``base.dim + len(integrate)``.
    names, scales, offsets : tuple, ndarray, ndarray
        Entry names (``"int_dy_S[k]"`` for the integrals, after ``base``'s entries), the
        raw units per observation unit and the offsets (0 for an integral).
    """

    def __init__(self, base: ObservationBuilder, integrate: Sequence[str]) -> None:
        bad = [s for s in integrate if s not in base.signals]
        if bad or not integrate or len(set(integrate)) != len(integrate):
            raise ValueError(
                f"integrate: distinct signals of the observation {base.signals} "
                f"required, got {list(integrate)}"
            )
        self.base = base
        self.integrate = tuple(integrate)
        self.signals = base.signals
        self.history, self.command_history = base.history, base.command_history
        self.delta_max, self.dt = base.delta_max, base.dt
        self.dim = base.dim + len(self.integrate)
        self.names = (*base.names, *(f"int_{s}[k]" for s in self.integrate))
        self._int_scale = np.array([_signals.signal(s).scale * 1.0 for s in self.integrate])
        self.scales = np.concatenate([base.scales, self._int_scale])
        self.offsets = np.concatenate([base.offsets, np.zeros(len(self.integrate))])

    def linear_map(self) -> ct.StateSpace:
        """The exact map from ``[*signals, delta]`` (raw units) to the observation minus its
        constant part, as :meth:`ObservationBuilder.linear_map`, with one more state per
        integral, ``x_{k+1} = x_k + dt (s_k - c_s)``, and output ``(x_k + dt (s_k - c_s)) /
        sigma_I``. The offsets ``c_s`` are constants and, like the base's, left out."""
        M = self.base.linear_map()
        n, m = M.nstates, M.ninputs
        q = len(self.integrate)
        col = [self.signals.index(s) for s in self.integrate]
        A = np.block([[M.A, np.zeros((n, q))], [np.zeros((q, n)), np.eye(q)]])
        Bi = np.zeros((q, m))
        Bi[np.arange(q), col] = self.dt
        B = np.vstack([M.B, Bi])
        inv = 1.0 / self._int_scale
        C = np.block([[M.C, np.zeros((M.noutputs, q))], [np.zeros((q, n)), np.diag(inv)]])
        D = np.vstack([M.D, inv[:, None] * Bi])
        return ct.ss(
            A,
            B,
            C,
            D,
            self.dt,
            inputs=list(M.input_labels),
            outputs=list(self.names),
            states=[*M.state_labels, *(f"int_{s}" for s in self.integrate)],
            name="observation",
        )
