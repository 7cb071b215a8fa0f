"""The observation of the lane-keeping env: normalized measurements with history.

The observation at sample k is, for the observed signals ``s_1 .. s_S`` (a subset of the
table :mod:`lanekeep_env.signals`), ``H`` measurement lags and ``H_u`` command lags,

.. math::
    o_k = \\Big[\\tfrac{y_k - c}{\\sigma},\\ \\tfrac{y_{k-1} - c}{\\sigma},\\ \\dots,\\
          \\tfrac{y_{k-H} - c}{\\sigma},\\ \\tfrac{\\delta_{k-1}}{\\delta_{max}},\\ \\dots,\\
          \\tfrac{\\delta_{k-H_u}}{\\delta_{max}}\\Big]

with ``y_k`` the vector of measured signals (noisy, raw units), ``c`` and ``sigma`` the
per-signal offsets and scales (``Signal.offset``, ``Signal.scale`` of the table) and
``delta_{k-i}`` the
past steering commands [rad] (the policy's own, before the actuator's rate limit). Entry
names are ``"dy_S[k]"``, ``"dy_S[k-1]"``, ..., ``"delta[k-1]"``. At reset the measurement
history is filled with the first measurement and the command history with zeros.

The map from raw signals to the observation is linear plus a constant (the offsets):
:meth:`ObservationBuilder.linear_map` returns it as a discrete python-control StateSpace
(the shift register) from ``[y_k..., delta_k]`` to ``o_k - bias``, so that a memoryless
policy ``a_k = pi(o_k)``, linearized, is an LTI controller from the raw signals to delta.

The env's observation is computed by the compiled kernel (:mod:`lanekeep_env.kernel`,
float32); this builder gives its definition (names, scales, linear map) and runs a
learned policy outside the env (``agents.policy``, on the raw measurements).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import control as ct
import numpy as np

from . import signals as _signals

__all__ = ["ObservationBuilder"]


class ObservationBuilder:
    """Builds observations step by step; batched over ``n`` envs (``n = 1`` standalone).

    Parameters
    ----------
    signals : sequence of str
        Observed signals, from the table :mod:`lanekeep_env.signals`.
    history : int
        Past samples H of each signal (>= 0).
    command_history : int
        Past commands H_u (>= 0).
    delta_max : float
        Command scale [rad] (the env's steering limit).
    dt : float
        Sample period [s] of :meth:`linear_map`.
    n : int
        Batch size of the internal buffer.
    """

    def __init__(
        self,
        signals: Sequence[str],
        history: int,
        command_history: int,
        delta_max: float,
        dt: float,
        n: int = 1,
    ) -> None:
        known = _signals.measured()
        bad = [s for s in signals if s not in known]
        if bad or not signals:
            raise ValueError(f"signals: unknown {bad}; allowed: {known}")
        if history < 0 or command_history < 0:
            raise ValueError("history and command_history must be >= 0")
        if not delta_max > 0 or not dt > 0:
            raise ValueError("delta_max and dt must be > 0")
        self.signals = tuple(signals)
        self.history = int(history)
        self.command_history = int(command_history)
        self.delta_max = float(delta_max)
        self.dt = float(dt)
        S, H, Hu = len(self.signals), self.history, self.command_history
        self._ny = S * (H + 1)
        self.dim = self._ny + Hu
        names = [
            f"{s}[k]" if lag == 0 else f"{s}[k-{lag}]" for lag in range(H + 1) for s in self.signals
        ]
        names += [f"delta[k-{lag}]" for lag in range(1, Hu + 1)]
        #: Entry names, e.g. ``"dy_S[k-1]"``.
        self.names: tuple[str, ...] = tuple(names)
        sig_scale = np.array([_signals.signal(s).scale for s in self.signals])
        sig_off = np.array([_signals.signal(s).offset for s in self.signals])
        #: Scale of each entry (raw = obs * scale + offset), raw units.
        self.scales = np.concatenate([np.tile(sig_scale, H + 1), np.full(Hu, self.delta_max)])
        #: Offset of each entry, raw units.
        self.offsets = np.concatenate([np.tile(sig_off, H + 1), np.zeros(Hu)])
        #: Constant part of the observation, ``-offsets / scales``.
        self.bias = -self.offsets / self.scales
        self._inv = 1.0 / sig_scale
        self._off = sig_off
        self._dinv = 1.0 / self.delta_max
        self._inv_l = self._inv.tolist()
        self._off_l = self._off.tolist()
        self.n = int(n)
        self.buffer = np.zeros((self.n, self.dim))
        self._spare = np.zeros((self.n, self.dim))  # push writes here, then swaps

    # ------------------------------------------------------------------ batched API
    def reset_rows(self, rows, y: np.ndarray) -> None:
        """Start the episodes of ``rows`` from measurements ``y`` (len(rows), S), raw units."""
        yn = (y - self._off) * self._inv
        self.buffer[rows, : self._ny] = np.tile(yn, (1, self.history + 1))
        self.buffer[rows, self._ny :] = 0.0

    def push(self, y: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """Advance all ``n`` rows: ``y`` (n, S) raw measurements, ``delta`` (n,) commands [rad].

        Returns the internal buffer (n, dim) (a view, overwritten by the next call).
        """
        old, b, S, ny = self.buffer, self._spare, len(self.signals), self._ny
        if self.history:
            b[:, S:ny] = old[:, : ny - S]
        np.multiply(np.subtract(y, self._off, out=b[:, :S]), self._inv, out=b[:, :S])
        if self.command_history:
            b[:, ny + 1 :] = old[:, ny:-1]
            np.multiply(delta, self._dinv, out=b[:, ny])
        self.buffer, self._spare = b, old
        return b

    # ------------------------------------------------------------------ standalone API
    def _values(self, y: Mapping[str, float]) -> list[float]:
        try:
            return [float(y[s]) for s in self.signals]
        except KeyError as e:
            raise ValueError(f"y: missing measured signal {e.args[0]!r}") from None

    def reset_list(self, y: Sequence[float]) -> list[float]:
        """Single-env form of :meth:`reset_rows`: raw values ``y`` (signal order) -> entries."""
        yn = [(a - c) * i for a, c, i in zip(y, self._off_l, self._inv_l, strict=True)]
        self._list = yn * (self.history + 1) + [0.0] * self.command_history
        return self._list

    def push_list(self, y: Sequence[float], delta: float) -> list[float]:
        """Single-env form of :meth:`push` on Python floats (same arithmetic, same result)."""
        old, ny, S = self._list, self._ny, len(self.signals)
        yn = [(a - c) * i for a, c, i in zip(y, self._off_l, self._inv_l, strict=True)]
        cmd = [delta * self._dinv, *old[ny : ny + self.command_history - 1]]
        cmd = cmd if self.command_history else []
        self._list = yn + old[: ny - S] + cmd
        return self._list

    def reset(self, y: Mapping[str, float]) -> np.ndarray:
        """First observation (dim,) from the measurements ``y`` by name (raw units)."""
        return np.array(self.reset_list(self._values(y)))

    def step(self, y: Mapping[str, float], delta: float) -> np.ndarray:
        """Next observation from measurements ``y`` and the last command ``delta`` [rad]."""
        if not hasattr(self, "_list"):
            raise RuntimeError("call reset() before step()")
        return np.array(self.push_list(self._values(y), float(delta)))

    def raw(self, obs: np.ndarray) -> dict[str, float]:
        """Raw values of all entries of an observation, by entry name (inverse map)."""
        vals = np.asarray(obs, dtype=float) * self.scales + self.offsets
        return dict(zip(self.names, vals.tolist(), strict=True))

    # ------------------------------------------------------------------ linear map
    def initial_state(self, y0: Mapping[str, float]) -> np.ndarray:
        """State of :meth:`linear_map` matching :meth:`reset` with ``y0`` (raw units)."""
        y = np.array(self._values(y0))
        return np.concatenate([np.tile(y, self.history), np.zeros(self.command_history)])

    def linear_map(self) -> ct.StateSpace:
        """The exact map from raw signals to the observation as a discrete StateSpace.

        Inputs ``[*signals, "delta"]`` (raw units, [rad] for delta), outputs the entry
        names (the observation minus :attr:`bias`), states the past raw values
        ``"<signal>[k-i]"`` and ``"delta[k-i]"``; ``dt`` the sample period. With the state
        :meth:`initial_state` it reproduces :meth:`reset` / :meth:`step` exactly.
        """
        S, H, Hu = len(self.signals), self.history, self.command_history
        nx, nu = S * H + Hu, S + 1
        A = np.zeros((nx, nx))
        B = np.zeros((nx, nu))
        C = np.zeros((self.dim, nx))
        D = np.zeros((self.dim, nu))
        inv = self._inv
        for j in range(S):
            D[j, j] = inv[j]  # current sample
            if H:
                B[j, j] = 1.0  # state y[k-1] <- y_k
            for lag in range(1, H + 1):
                xi = (lag - 1) * S + j
                C[lag * S + j, xi] = inv[j]
                if lag < H:
                    A[xi + S, xi] = 1.0
        off = S * H
        for lag in range(1, Hu + 1):
            xi = off + lag - 1
            C[self._ny + lag - 1, xi] = self._dinv
            if lag == 1:
                B[xi, S] = 1.0
            else:
                A[xi, xi - 1] = 1.0
        states = [f"{s}[k-{lag}]" for lag in range(1, H + 1) for s in self.signals]
        states += [f"delta[k-{lag}]" for lag in range(1, Hu + 1)]
        return ct.ss(
            A,
            B,
            C,
            D,
            self.dt,
            inputs=[*self.signals, "delta"],
            outputs=list(self.names),
            states=states,
            name="observation",
        )
