"""The measured signals: one declarative table read by the env, the kernel and the analysis.

Each :class:`Signal` says what a sensor measures and how the env treats it:

{table}

- ``noise``: the default standard deviation of the additive white noise [unit]; a
  :class:`~lanekeep_env.scenarios.Scenario` field ``noise_<name>``, where it exists,
  overrides it (:func:`noise_std`).
- ``offset``, ``scale``: the observation entry is ``(measured - offset) / scale``
  (:mod:`lanekeep_env.observation`). Scales: 0.15 m (the requirement), 0.2 rad/s (about
  ``v rho_max`` at 10 m/s), 15 m/s, 0.005 1/m (about 0.2 g / (20 m/s)^2, eq. 10); the
  offset 25 m/s is the middle of the 10-40 m/s range.
- ``source``: the true value that is measured, a row of the kernel's info block
  (:data:`lanekeep_env.kernel.INFO`): a plant output of
  :data:`lanekeep_env.discretize.STEP_OUTPUTS` or an episode quantity (``v``, ``rho_ref``).
  A sensor of a plant output not yet among them also needs that output in
  ``STEP_OUTPUTS`` and in the kernel's output map (``kernel._outputs``, checked against
  ``output_matrix`` by ``kernel.pack_step``).
- ``role``: ``"feedback"`` (a plant output inside the steering loop, the audit breaks the
  loop through it), ``"feedforward"`` (from the road, outside the loop) or
  ``"scheduling"`` (an operating-point variable, not an input of the LTI form at fixed v).

The env measures every signal of the table at each sample, in table order (the order of
the noise draws and of ``info["measured"]``); a scenario observes the subset
``Scenario.observe``. A new sensor is one more entry, e.g. a lateral accelerometer
``Signal("ay_S", "m/s^2", "lateral acceleration at S", 0.05, 0.0, 2.0, "ay_S",
"feedback")`` (:func:`add_signal` adds one at run time, e.g. in a test). Adding a signal
changes the noise draws of every signal after the first sample (the draws are
interleaved), so results for a seed are reproducible for a fixed table.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator, Mapping
from typing import Any

__all__ = [
    "ROLES",
    "Signal",
    "SignalNames",
    "add_signal",
    "measured",
    "noise_std",
    "rst_table",
    "signal",
    "table",
]

#: Roles of a signal in the steering loop.
ROLES = ("feedback", "feedforward", "scheduling")


@dataclasses.dataclass(frozen=True)
class Signal:
    """One measured signal (see the module docstring).

    Attributes
    ----------
    name : str
        Name of the measurement (``info["measured"][name]``, ``Scenario.observe``).
    unit : str
        SI unit of the raw value.
    description : str
        What is measured.
    noise : float
        Default standard deviation of the white measurement noise [unit], >= 0.
    offset : float
        Observation offset c [unit].
    scale : float
        Observation scale sigma [unit], > 0.
    source : str
        The true value measured: an entry of :data:`lanekeep_env.kernel.INFO` (checked
        when an env is built).
    role : str
        One of :data:`ROLES`.
    """

    name: str
    unit: str
    description: str
    noise: float
    offset: float
    scale: float
    source: str
    role: str

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"name must be an identifier, got {self.name!r}")
        if not self.noise >= 0.0:
            raise ValueError(f"noise of {self.name} must be >= 0, got {self.noise!r}")
        if not self.scale > 0.0:
            raise ValueError(f"scale of {self.name} must be > 0, got {self.scale!r}")
        if self.role not in ROLES:
            raise ValueError(f"role of {self.name} must be one of {ROLES}, got {self.role!r}")

    @property
    def displacement(self) -> bool:
        """A displacement sensor (feedback in metres): the audit's noise gain sums these."""
        return self.role == "feedback" and self.unit == "m"


_TABLE: dict[str, Signal] = {}


def _add(*args: Any) -> None:
    s = Signal(*args)
    _TABLE[s.name] = s


_add(
    "dy_S",
    "m",
    "lateral displacement at the front sensor S, d_S ahead of the CG [m]",
    0.01,
    0.0,
    0.15,
    "dy_S",
    "feedback",
)
_add(
    "dy_T",
    "m",
    "lateral displacement at the tail sensor T, d_T behind the CG [m]",
    0.01,
    0.0,
    0.15,
    "dy_T",
    "feedback",
)
_add("r", "rad/s", "yaw rate from a gyro [rad/s]", 0.002, 0.0, 0.2, "r", "feedback")
_add("v", "m/s", "speed [m/s]", 0.1, 25.0, 15.0, "v", "scheduling")
_add(
    "rho_ref",
    "1/m",
    "curvature preview: road curvature at the CG's position [1/m]",
    1e-5,
    0.0,
    0.005,
    "rho_ref",
    "feedforward",
)


def rst_table(
    columns: tuple[str, ...] = ("name", "unit", "noise", "offset", "scale", "source", "role"),
) -> str:
    """The table (or ``columns`` of it) as a reStructuredText simple table (the docs)."""
    rows = [columns] + [
        tuple(
            f"``{getattr(s, c)}``" if c in ("name", "source") else str(getattr(s, c))
            for c in columns
        )
        for s in _TABLE.values()
    ]
    widths = [max(len(r[j]) for r in rows) for j in range(len(columns))]
    rule = "  ".join("=" * w for w in widths)
    lines = ["  ".join(x.ljust(w) for x, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    return "\n".join([rule, lines[0], rule, *lines[1:], rule])


def table() -> tuple[Signal, ...]:
    """The signals, in table order (the measurement order)."""
    return tuple(_TABLE.values())


def measured() -> tuple[str, ...]:
    """Names of the measured signals, in table order."""
    return tuple(_TABLE)


def signal(name: str) -> Signal:
    """The table entry of ``name``; ``ValueError`` naming the known signals if absent."""
    try:
        return _TABLE[name]
    except KeyError:
        raise ValueError(f"signal: unknown {name!r}; known: {tuple(_TABLE)}") from None


def noise_std(scenario: Any, names: tuple[str, ...] | None = None) -> tuple[float, ...]:
    """Noise standard deviations of ``names`` (default: all, table order) [their units]:
    the scenario's field ``noise_<name>`` if it has one, else the table's ``noise``."""
    names = measured() if names is None else names
    return tuple(float(getattr(scenario, f"noise_{n}", signal(n).noise)) for n in names)


@contextlib.contextmanager
def add_signal(sig: Signal) -> Iterator[Signal]:
    """Add ``sig`` to the table for the duration of a ``with`` block (then remove it).

    Envs built inside the block measure it; it may be observed (``Scenario.observe``) and
    read by controllers. Raises ``ValueError`` if the name is taken.
    """
    if sig.name in _TABLE:
        raise ValueError(f"sig: a signal named {sig.name!r} exists")
    _TABLE[sig.name] = sig
    try:
        yield sig
    finally:
        del _TABLE[sig.name]


class SignalNames(Mapping[str, str]):
    """Live read-only view of the table: signal name -> description, optionally only the
    signals of one role (``role``) or the displacement sensors (``displacement=True``).

    It follows :func:`add_signal`; ``tuple(view)`` lists the names, ``+`` concatenates as
    tuples.
    """

    def __init__(self, role: str | None = None, *, displacement: bool = False) -> None:
        if role is not None and role not in ROLES:
            raise ValueError(f"role must be one of {ROLES} or None, got {role!r}")
        self._role, self._disp = role, displacement

    def _keep(self, s: Signal) -> bool:
        return (self._role is None or s.role == self._role) and (not self._disp or s.displacement)

    def __getitem__(self, name: str) -> str:
        s = _TABLE.get(name)
        if s is None or not self._keep(s):
            raise KeyError(name)
        return s.description

    def __iter__(self) -> Iterator[str]:
        return iter([n for n, s in _TABLE.items() if self._keep(s)])

    def __len__(self) -> int:
        return sum(1 for s in _TABLE.values() if self._keep(s))

    def __add__(self, other: Any) -> tuple[str, ...]:
        return tuple(self) + tuple(other)

    def __radd__(self, other: Any) -> tuple[str, ...]:
        return tuple(other) + tuple(self)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, tuple):
            return tuple(self) == other
        return super().__eq__(other)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"SignalNames({tuple(self)})"


__doc__ = __doc__.replace("{table}", rst_table())
