"""The controller abstraction shared by classical and learned steering controllers.

A controller maps the env's raw measurements (named signals, see :data:`SIGNALS`) to the
commanded steering angle ``delta`` [rad]. Every controller has

(a) a linear time-invariant form at an operating point, :meth:`Controller.lti`, a
    python-control ``StateSpace`` (continuous, dt = 0, or discrete, dt > 0) whose inputs are
    named after the signals in :attr:`Controller.inputs` and whose one output is ``delta``;
(b) a stateful policy that runs in the env, :meth:`Controller.reset` and
    :meth:`Controller.act`, consistent with (a).

Sign convention: the LTI form is the controller as implemented, ``delta = K(s) y``. A
displacement feedback that stabilises the car has K = -C(s) with C > 0 (see
:mod:`lanekeep_env.plant`). The loop broken at the steering command is L(s) = -K(s) P(s)
with P the plant from ``delta`` to the measured signals, so that negative-feedback margin
formulas apply to L.

Sensor geometry: the env places its sensors at the ``SensorGeometry`` of its config. A
controller designed for a particular geometry (e.g. a true look-ahead sensor at d_S = 16.9 m,
Case I of section 4.1) says so in :attr:`Controller.required_geometry`; the audit and the
evaluation must then build the plant / env with that geometry. ``None`` means the
controller works with whatever geometry the env has (its LTI form does not depend on it).
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType

import control as ct
import numpy as np

from .params import SensorGeometry
from .signals import SignalNames

__all__ = ["SIGNALS", "BatchAct", "Controller", "LTIController", "check_command", "sampled"]

#: A batched policy step: measurements by signal name, arrays (n,) -> commands (n,) [rad].
BatchAct = Callable[[Mapping[str, np.ndarray]], np.ndarray]

#: Measured signals a controller may read, name -> description with unit: a live view of
#: the table :mod:`lanekeep_env.signals`. ``v`` is a scheduling variable: it is read by the
#: policy but does not appear as an input of the LTI form at fixed v.
SIGNALS: Mapping[str, str] = SignalNames()
_SCHEDULING = SignalNames("scheduling")


def sampled(sys: ct.StateSpace, dt: float, method: str = "tustin") -> ct.StateSpace:
    """A continuous form (dt 0 or None) sampled at ``dt`` [s] by ``ct.sample_system`` with
    ``method``, keeping the signal names."""
    d = ct.sample_system(ct.ss(sys.A, sys.B, sys.C, sys.D, 0), dt, method=method)
    return ct.ss(
        d.A,
        d.B,
        d.C,
        d.D,
        dt,
        inputs=list(sys.input_labels),
        outputs=list(sys.output_labels),
        name=sys.name,
    )


def check_command(delta: float, name: str = "delta") -> float:
    """Return ``delta`` as float, or raise a ``ValueError`` if it is NaN or infinite."""
    delta = float(delta)
    if not math.isfinite(delta):
        raise ValueError(f"{name} (steering command) must be finite, got {delta!r}")
    return delta


class Controller(ABC):
    """A steering controller: an LTI form for analysis and a policy for the env.

    Attributes
    ----------
    name : str
        Registry name (e.g. ``"case1"``) or run directory.
    inputs : tuple of str
        The measured signals it reads, from :data:`SIGNALS`, in the order of the LTI form's
        inputs (``v`` excluded from the LTI inputs: it is the operating point).
    required_geometry : SensorGeometry or None
        The sensor geometry (d_S ahead of, d_T behind the CG [m]) the design assumes, or
        None if it works with the env's geometry. Analyses must build the plant with it.
    parameters : dict
        Design parameters (name -> value, units in the name or in :attr:`sources`).
    sources : dict
        Where each parameter comes from (paper section / equation, or the stated criterion
        it was chosen by).
    output_limit : float or None
        The command [rad] at which the controller's own output saturates (a learned
        policy's output clip ``delta_max``), or None if it has none.
    """

    name: str = "controller"
    output_limit: float | None = None
    inputs: tuple[str, ...] = ("dy_S",)
    required_geometry: SensorGeometry | None = None
    parameters: Mapping[str, object] = MappingProxyType({})  # read-only default
    sources: Mapping[str, str] = MappingProxyType({})

    @property
    def lti_inputs(self) -> tuple[str, ...]:
        """Inputs of the LTI form: :attr:`inputs` without the scheduling variables (``v``;
        role ``"scheduling"`` in the table :mod:`lanekeep_env.signals`)."""
        return tuple(s for s in self.inputs if s not in _SCHEDULING)

    @abstractmethod
    def lti(self, v: float) -> ct.StateSpace:
        """The LTI form at speed ``v`` [m/s]: inputs :attr:`lti_inputs`, output ``delta``."""

    @abstractmethod
    def reset(self, *, v: float, dt: float) -> None:
        """Start an episode at speed ``v`` [m/s] with control period ``dt`` [s]."""

    @abstractmethod
    def act(self, y: Mapping[str, float]) -> float:
        """One control step: measurements ``y`` (by signal name) -> command ``delta`` [rad]."""

    #: ``ct.sample_system`` method that turns a continuous LTI form into the policy the env
    #: runs (see :meth:`discrete`).
    method: str = "tustin"

    def discrete(self, v: float, dt: float) -> ct.StateSpace:
        """The LTI form at ``v`` as it runs in the env at control period ``dt`` [s].

        A continuous form is sampled with :attr:`method` (the controller's own
        discretization, what :meth:`act` executes); a discrete form must already have
        period ``dt``.
        """
        sys = ct.ss(self.lti(v))
        if sys.dt is None or sys.dt == 0:
            return sampled(sys, dt, self.method)
        if not math.isclose(float(sys.dt), dt, rel_tol=1e-9):
            raise ValueError(
                f"dt: controller {self.name} is discrete with dt={sys.dt}, env dt={dt}"
            )
        return sys

    def describe(self) -> str:
        """One-line description for listings (first docstring line by default)."""
        doc = (type(self).__doc__ or "").strip().splitlines()
        return doc[0] if doc else type(self).__name__

    def batch(self, n: int, *, v: float, dt: float) -> BatchAct:
        """``n`` independent copies of the policy, started by ``reset(v=v, dt=dt)``.

        Returns a function ``act(y) -> delta``: ``y`` maps each signal name to an array (n,)
        of measurements, ``delta`` the (n,) commands [rad]; row ``i`` is exactly the
        sequence of :meth:`act` of a controller fed row ``i``. This default runs ``n``
        deep copies one by one; subclasses vectorize it.
        """
        copies = [copy.deepcopy(self) for _ in range(int(n))]
        for c in copies:
            c.reset(v=v, dt=dt)

        def act(y: Mapping[str, np.ndarray]) -> np.ndarray:
            cols = {s: np.asarray(y[s], dtype=float) for s in self.inputs}
            return np.array(
                [c.act({s: float(x[i]) for s, x in cols.items()}) for i, c in enumerate(copies)]
            )

        return act


class LTIController(Controller):
    """A controller that *is* its LTI form: the policy runs ``lti(v)`` discretized at ``dt``.

    Parameters
    ----------
    name : str
        Registry name.
    inputs : sequence of str
        Signals read (see :data:`SIGNALS`).
    lti_fn : callable ``v -> StateSpace``
        The design, scheduled on speed. Continuous forms are discretized at the env's
        period with ``method`` at :meth:`reset`; discrete forms must have dt equal to it.
    method : str
        ``ct.sample_system`` method for continuous designs (default ``"tustin"``).
    description : str
        One line for listings.
    required_geometry : SensorGeometry, optional
        Sensor geometry the design needs (see :class:`Controller`); None: any.
    parameters, sources : dict, optional
        Design parameters and where they come from (see :class:`Controller`).
    """

    def __init__(
        self,
        name: str,
        inputs: Sequence[str],
        lti_fn: Callable[[float], ct.StateSpace],
        *,
        method: str = "tustin",
        description: str = "",
        required_geometry: SensorGeometry | None = None,
        parameters: Mapping[str, object] | None = None,
        sources: Mapping[str, str] | None = None,
    ) -> None:
        unknown = [s for s in inputs if s not in SIGNALS]
        if unknown:
            raise ValueError(f"inputs: unknown signal(s) {unknown}; allowed: {sorted(SIGNALS)}")
        self.name = name
        self.inputs = tuple(inputs)
        self._lti_fn = lti_fn
        self.method = method
        self.description = description
        self.required_geometry = required_geometry
        self.parameters = dict(parameters or {})
        self.sources = dict(sources or {})
        self._sys: ct.StateSpace | None = None
        self._x: np.ndarray | None = None

    def describe(self) -> str:
        return self.description or super().describe()

    def lti(self, v: float) -> ct.StateSpace:
        sys = ct.ss(self._lti_fn(float(v)))
        return ct.ss(
            sys.A,
            sys.B,
            sys.C,
            sys.D,
            sys.dt,
            inputs=list(self.lti_inputs),
            outputs=["delta"],
            name=self.name.replace(".", "_"),  # python-control refuses '.' in a name (a path)
        )

    def reset(self, *, v: float, dt: float) -> None:
        self._sys = self.discrete(v, dt)
        self._x = np.zeros(self._sys.nstates)

    def batch(self, n: int, *, v: float, dt: float) -> BatchAct:
        """Vectorized :meth:`Controller.batch`: the same state update on (n, states) arrays."""
        sys = self.discrete(v, dt)
        A, B, C, D = sys.A, sys.B, sys.C, sys.D
        x = np.zeros((int(n), sys.nstates))
        names = self.lti_inputs

        def act(y: Mapping[str, np.ndarray]) -> np.ndarray:
            nonlocal x
            u = np.stack([np.asarray(y[s], dtype=float) for s in names], axis=1)
            out = x @ C.T + u @ D.T
            x = x @ A.T + u @ B.T
            if not np.isfinite(out).all():
                raise ValueError(f"{self.name}: non-finite steering command")
            return out[:, 0]

        return act

    def act(self, y: Mapping[str, float]) -> float:
        if self._sys is None or self._x is None:
            raise RuntimeError(f"{self.name}: call reset() before act()")
        u = np.array([float(y[s]) for s in self.lti_inputs])
        out = self._sys.C @ self._x + self._sys.D @ u
        self._x = self._sys.A @ self._x + self._sys.B @ u
        return check_command(out[0])
