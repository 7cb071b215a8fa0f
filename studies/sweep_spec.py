"""The spec of a sweep (``lanekeep sweep SPEC.yml``): which cells to train, evaluate and audit.

A spec is a YAML mapping with these top-level keys (anything else is refused, named):

``algos``
    Non-empty list of algorithms (``ppo``, ``sac``, ``td3``).
``presets``
    Non-empty list of preset names (``agents/presets/<algo>.yml``); every algorithm must
    have every preset.
``seeds``
    Non-empty list of distinct integers >= 0: one training run per seed.
``steps``
    Optional integer > 0: the env steps of every run, over the presets' own.
``scenarios``
    Optional non-empty list of training scenarios (default ``[train]``).
``env``
    Optional mapping of env kwargs over the presets' (as ``lanekeep train --env-kwargs``).
``classical``
    List of registered classical designs (``lanekeep controllers``) to compare against;
    may be empty.
``evaluation``
    Mapping: ``scenario`` (default ``nominal``), ``episodes`` (integer >= 1, default 20),
    ``seed`` (integer >= 0, default 0), optional ``env`` (scenario fields over the
    evaluation scenario, as ``lanekeep evaluate --env-kwargs``). Every controller runs the
    same episodes: episode i is ``reset(seed = seed + i)``.
``audit``
    Mapping with the lists ``v`` [m/s], ``mu`` [-] and ``actuator_hz`` [Hz] of the audit
    grid (defaults: the audit's own).

A *cell* is one training run (algorithm x preset x scenario x seed) followed by its
evaluation and audit, or one classical design's evaluation and audit. :func:`load_spec`
validates everything (including each cell's resolved training config and env kwargs)
before anything runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = ["TOP_KEYS", "Cell", "SweepSpec", "load_spec", "parse_spec"]

#: the allowed top-level keys and whether each is required
TOP_KEYS: dict[str, bool] = {
    "algos": True,
    "presets": True,
    "seeds": True,
    "steps": False,
    "scenarios": False,
    "env": False,
    "classical": True,
    "evaluation": True,
    "audit": False,
}
_EVAL_KEYS = ("scenario", "episodes", "seed", "env")
_AUDIT_KEYS = ("v", "mu", "actuator_hz")


@dataclass(frozen=True)
class Cell:
    """One unit of work of a sweep.

    Attributes
    ----------
    kind : str
        ``"learned"`` (train, evaluate, audit) or ``"classical"`` (evaluate, audit).
    name : str
        The configuration the cell belongs to: ``algo/preset/scenario`` for a learned cell
        (its seeds are the runs of one configuration), the design's name for a classical one.
    algo, preset, scenario : str
        Learned cells only (empty for classical ones).
    seed : int
        Training seed (learned cells; -1 for classical ones).
    """

    kind: str
    name: str
    algo: str = ""
    preset: str = ""
    scenario: str = ""
    seed: int = -1

    @property
    def id(self) -> str:
        """Directory name of the cell under ``DIR/cells``."""
        if self.kind == "classical":
            return f"classical-{self.name}"
        return f"{self.algo}-{self.preset}-{self.scenario}-seed{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "name": self.name,
            "algo": self.algo,
            "preset": self.preset,
            "scenario": self.scenario,
            "seed": self.seed,
            "id": self.id,
        }


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (see the module docstring for each field)."""

    algos: tuple[str, ...]
    presets: tuple[str, ...]
    seeds: tuple[int, ...]
    classical: tuple[str, ...]
    evaluation: dict[str, Any]
    audit: dict[str, tuple[float, ...]]
    steps: int | None = None
    scenarios: tuple[str, ...] = ("train",)
    env: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The spec as plain YAML/JSON data (what ``DIR/spec.yml`` holds)."""
        return {
            "algos": list(self.algos),
            "presets": list(self.presets),
            "seeds": list(self.seeds),
            "steps": self.steps,
            "scenarios": list(self.scenarios),
            "env": dict(self.env),
            "classical": list(self.classical),
            "evaluation": {
                k: (dict(v) if isinstance(v, dict) else v) for k, v in self.evaluation.items()
            },
            "audit": {k: list(v) for k, v in self.audit.items()},
        }

    def cells(self) -> list[Cell]:
        """Every cell: the classical designs first (cheap), then algo x preset x scenario x seed."""
        out = [Cell("classical", name) for name in self.classical]
        for algo in self.algos:
            for preset in self.presets:
                for scenario in self.scenarios:
                    for seed in self.seeds:
                        out.append(
                            Cell(
                                "learned",
                                f"{algo}/{preset}/{scenario}",
                                algo,
                                preset,
                                scenario,
                                seed,
                            )
                        )
        return out

    def train_config(self, cell: Cell):
        """The resolved :class:`agents.config.TrainConfig` of a learned cell."""
        from agents.config import resolve_config

        return resolve_config(
            algo=cell.algo,
            scenario=cell.scenario,
            preset=cell.preset,
            steps=self.steps,
            seed=cell.seed,
            env_kwargs=dict(self.env),
        )


def _fail(key: str, msg: str) -> ValueError:
    return ValueError(f"spec key '{key}': {msg}")


def _str_list(data: dict, key: str, *, allow_empty: bool = False) -> tuple[str, ...]:
    value = data[key]
    if not isinstance(value, list) or (not value and not allow_empty):
        raise _fail(key, f"expected a {'' if allow_empty else 'non-empty '}list, got {value!r}")
    for item in value:
        if not isinstance(item, str) or not item.strip():
            raise _fail(key, f"expected names (strings), got {item!r}")
    if len(set(value)) != len(value):
        raise _fail(key, f"duplicate entries in {value!r}")
    return tuple(value)


def _int(key: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise _fail(key, f"expected an integer >= {lo}, got {value!r}")
    return value


def _mapping(key: str, value: Any, allowed: tuple[str, ...]) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _fail(key, f"expected a mapping, got {value!r}")
    unknown = sorted(str(k) for k in value if k not in allowed)
    if unknown:
        raise _fail(key, f"unknown key(s) {unknown}; allowed: {', '.join(allowed)}")
    return dict(value)


def _float_list(key: str, value: Any) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise _fail(key, f"expected a non-empty list of numbers, got {value!r}")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise _fail(key, f"expected finite numbers, got {x!r}")
        out.append(float(x))
    return tuple(out)


def parse_spec(data: Any) -> SweepSpec:
    """Validate spec ``data`` (parsed YAML) into a :class:`SweepSpec`.

    Raises
    ------
    ValueError
        Naming the key and what is wrong: not a mapping, an unknown or missing key, a wrong
        type or range, an unknown algorithm, preset, scenario, classical design, env kwarg,
        or evaluation or audit value.
    """
    from agents.config import ALGOS
    from classical.registry import list_controllers
    from lanekeep_env.scenarios import SCENARIOS, get_scenario
    from studies.audit import DEFAULT_ACTUATOR_HZ, DEFAULT_MU, DEFAULT_V, check_grid

    if not isinstance(data, dict):
        raise ValueError(f"spec: expected a YAML mapping of keys, got {type(data).__name__}")
    unknown = sorted(str(k) for k in data if k not in TOP_KEYS)
    if unknown:
        raise ValueError(f"spec: unknown key(s) {unknown}; allowed: {', '.join(TOP_KEYS)}")
    missing = [k for k, required in TOP_KEYS.items() if required and k not in data]
    if missing:
        raise ValueError(f"spec: missing key(s) {missing}")

    algos = _str_list(data, "algos")
    for a in algos:
        if a not in ALGOS:
            raise _fail("algos", f"unknown algorithm {a!r}; allowed: {', '.join(ALGOS)}")
    presets = _str_list(data, "presets")
    seeds_raw = data["seeds"]
    if not isinstance(seeds_raw, list) or not seeds_raw:
        raise _fail("seeds", f"expected a non-empty list of integers >= 0, got {seeds_raw!r}")
    seeds = tuple(_int("seeds", s, 0) for s in seeds_raw)
    if len(set(seeds)) != len(seeds):
        raise _fail("seeds", f"duplicate seeds in {list(seeds)}")
    steps = data.get("steps")
    if steps is not None:
        steps = _int("steps", steps, 1)
    scenarios = _str_list(data, "scenarios") if "scenarios" in data else ("train",)
    for sc in (*scenarios,):
        if sc not in SCENARIOS:
            raise _fail("scenarios", f"unknown scenario {sc!r}; allowed: {', '.join(SCENARIOS)}")
    env = data.get("env") or {}
    if not isinstance(env, dict):
        raise _fail("env", f"expected a mapping of env kwargs, got {env!r}")
    classical = _str_list(data, "classical", allow_empty=True)
    known = list_controllers()
    for name in classical:
        if name not in known:
            raise _fail("classical", f"unknown design {name!r}; allowed: {', '.join(known)}")

    ev = _mapping("evaluation", data["evaluation"], _EVAL_KEYS)
    evaluation = {
        "scenario": ev.get("scenario", "nominal"),
        "episodes": _int("evaluation.episodes", ev.get("episodes", 20), 1),
        "seed": _int("evaluation.seed", ev.get("seed", 0), 0),
        "env": ev.get("env") or {},
    }
    if evaluation["scenario"] not in SCENARIOS:
        raise _fail(
            "evaluation.scenario",
            f"unknown scenario {evaluation['scenario']!r}; allowed: {', '.join(SCENARIOS)}",
        )
    if not isinstance(evaluation["env"], dict):
        raise _fail("evaluation.env", f"expected a mapping, got {evaluation['env']!r}")
    try:
        get_scenario(evaluation["scenario"], **evaluation["env"])
    except (TypeError, ValueError) as exc:
        raise _fail("evaluation.env", str(exc)) from None

    au = _mapping("audit", data.get("audit"), _AUDIT_KEYS)
    defaults = {"v": DEFAULT_V, "mu": DEFAULT_MU, "actuator_hz": DEFAULT_ACTUATOR_HZ}
    audit = {
        k: _float_list(f"audit.{k}", au[k]) if k in au else tuple(defaults[k]) for k in _AUDIT_KEYS
    }
    try:
        check_grid(list(audit["v"]), list(audit["mu"]), list(audit["actuator_hz"]))
    except ValueError as exc:
        raise _fail("audit", str(exc)) from None

    spec = SweepSpec(
        algos=algos,
        presets=presets,
        seeds=seeds,
        classical=classical,
        evaluation=evaluation,
        audit=audit,
        steps=steps,
        scenarios=scenarios,
        env=dict(env),
    )
    from agents.run_dir import make_env

    for cell in spec.cells():
        if cell.kind != "learned" or cell.seed != seeds[0]:
            continue
        try:
            cfg = spec.train_config(cell)
            make_env(cfg.scenario, cfg.env).close()
        except (TypeError, ValueError) as exc:
            key = "env" if env else "presets"
            raise _fail(key, f"cell {cell.name}: {exc}") from None
    return spec


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate the YAML spec at ``path`` (see :func:`parse_spec`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SPEC {path}: no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"SPEC {path}: not valid YAML ({exc})".replace("\n", " ")) from None
    except UnicodeDecodeError:
        raise ValueError(f"SPEC {path}: not a text file") from None
    return parse_spec(data)
