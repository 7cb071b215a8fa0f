"""Training configuration: presets shipped as YAML, command-line overrides, validation.

Preset files live in ``agents/presets/<algo>.yml``, keyed by scenario with a ``default``
fallback (lanekeep's own layout, keyed like rl-zoo3's files but not loadable by rl-zoo3:
its hyperparameter files have other keys). Each scenario maps preset names to::

    {n_envs: int, vec_env: batched | dummy, steps: int, hyperparams: {...SB3 kwargs...},
     env: {...env kwargs...},
     eval: {scenario: str, env: {...}}}   # optional: where the periodic evaluation runs

Overrides come as ``key:value`` strings (``learning_rate:1e-3``, ``policy_kwargs:{net_arch:
[64, 64]}``); values are parsed as YAML. An unknown hyperparameter (not an argument of the
SB3 algorithm's constructor) is an error that names it.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from importlib import resources
from typing import Any

import yaml

__all__ = [
    "ACTIVATIONS",
    "ALGOS",
    "VEC_ENVS",
    "TrainConfig",
    "algo_class",
    "load_preset",
    "parse_overrides",
    "resolve_config",
]

#: Supported algorithms.
ALGOS = ("ppo", "sac", "td3")

#: Backends of the training envs (:func:`agents.run_dir.make_training_env`): the compiled
#: batch of :class:`lanekeep_env.sb3_vec_env.SB3VecEnv`, or a ``DummyVecEnv`` of single envs.
VEC_ENVS = ("batched", "dummy")

#: Names allowed for ``policy_kwargs.activation_fn`` in presets and overrides (YAML holds
#: the name; :func:`sb3_hyperparams` gives SB3 the torch class).
ACTIVATIONS = ("tanh", "relu", "elu", "leaky_relu", "silu")

#: Keys of the SB3 constructors that lanekeep sets itself and a preset may not.
_RESERVED = {"env", "policy", "seed", "tensorboard_log", "verbose", "device", "_init_setup_model"}


def algo_class(algo: str):
    """The stable-baselines3 class for ``algo`` (``ppo``, ``sac`` or ``td3``)."""
    if algo not in ALGOS:
        raise ValueError(f"--algo: unknown algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


def _preset_file(algo: str) -> dict[str, Any]:
    text = resources.files("agents").joinpath("presets", f"{algo}.yml").read_text()
    data = yaml.safe_load(text)
    if not isinstance(data, dict):
        raise ValueError(f"preset file for {algo} is not a mapping")
    return data


def load_preset(algo: str, scenario: str, preset: str) -> dict[str, Any]:
    """The preset ``preset`` of ``algo`` for ``scenario`` (falling back to ``default``)."""
    algo_class(algo)
    data = _preset_file(algo)
    table = data.get(scenario) or {}
    if preset not in table:
        table = data.get("default", {})
    if preset not in table:
        known = sorted(set(data.get(scenario, {}) or {}) | set(data.get("default", {}) or {}))
        raise ValueError(
            f"--preset: unknown preset {preset!r} for {algo}/{scenario}; known: {', '.join(known)}"
        )
    return dict(table[preset])


def parse_overrides(items: list[str] | None, what: str) -> dict[str, Any]:
    """Parse ``key:value`` strings (values as YAML) into a dict; ``what`` names the flag."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition(":")
        if not sep or not key.strip():
            raise ValueError(f"{what}: expected key:value, got {item!r}")
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ValueError(f"{what}: cannot parse the value of {key!r}: {exc}") from None
        if isinstance(parsed, str):  # YAML 1.1 reads "1e-3" as a string; numbers win
            try:
                parsed = float(parsed)
            except ValueError:
                pass
        out[key.strip()] = parsed
    return out


def sb3_hyperparams(
    hyperparams: dict[str, Any], observe: Sequence[str] | None = None
) -> dict[str, Any]:
    """The keyword arguments for the SB3 constructor: ``policy_kwargs.activation_fn`` given
    by name (:data:`ACTIVATIONS`) becomes the torch module class, and
    ``policy_kwargs.features_extractor_class`` given by name (:data:`agents.scheduled.
    EXTRACTORS`) the extractor class, resolved against ``observe`` (the env's observed
    signals)."""
    out = dict(hyperparams)
    pk = out.get("policy_kwargs")
    if isinstance(pk, dict) and isinstance(pk.get("features_extractor_class"), str):
        from .scheduled import resolve_extractor

        if observe is None:
            raise ValueError("sb3_hyperparams: a named features extractor needs observe")
        pk = out["policy_kwargs"] = resolve_extractor(pk, observe)
    if isinstance(pk, dict) and isinstance(pk.get("activation_fn"), str):
        import torch.nn as nn

        classes = {
            "tanh": nn.Tanh,
            "relu": nn.ReLU,
            "elu": nn.ELU,
            "leaky_relu": nn.LeakyReLU,
            "silu": nn.SiLU,
        }
        out["policy_kwargs"] = {**pk, "activation_fn": classes[pk["activation_fn"]]}
    return out


#: Most parallel training envs: the largest batch the env benchmarks measure (a PPO
#: rollout holds n_steps x n_envs transitions in memory, 8 M at 512 steps).
MAX_N_ENVS = 16384
#: Ranges of the numeric SB3 hyperparameters (those a preset or ``--params`` may set):
#: name -> (low, high, low included, integer). stable-baselines3 checks few of them: a
#: gamma of 1.5 or a learning rate of 0 trains without an error, ``n_epochs: 0`` fails after
#: the first rollout, a NaN one halfway through training.
HYPERPARAM_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "learning_rate": (0.0, math.inf, False, False),
    "gamma": (0.0, 1.0, True, False),
    "gae_lambda": (0.0, 1.0, True, False),
    "tau": (0.0, 1.0, False, False),
    "clip_range": (0.0, math.inf, False, False),
    "ent_coef": (0.0, math.inf, True, False),
    "vf_coef": (0.0, math.inf, True, False),
    "max_grad_norm": (0.0, math.inf, False, False),
    "target_kl": (0.0, math.inf, False, False),
    "sde_sample_freq": (-1.0, math.inf, True, True),
    "n_steps": (1.0, math.inf, True, True),  # PPO: SB3 checks n_steps x n_envs > 1
    "batch_size": (1.0, math.inf, True, True),  # PPO: SB3 checks > 1
    "n_epochs": (1.0, math.inf, True, True),
    "buffer_size": (1.0, math.inf, True, True),
    "learning_starts": (0.0, math.inf, True, True),
    "gradient_steps": (-1.0, math.inf, True, True),
    "policy_delay": (1.0, math.inf, True, True),
    "target_policy_noise": (0.0, math.inf, True, False),
    "target_noise_clip": (0.0, math.inf, True, False),
}


def _check_hyperparam_values(hyperparams: dict[str, Any], where: str = "") -> None:
    """Every number of ``hyperparams`` (in nested mappings and lists too) finite, and those
    of :data:`HYPERPARAM_RANGES` in their range (integers given as integers, not 1e3); a
    ``ValueError`` naming the key."""
    for key, value in hyperparams.items():
        name = f"{where}{key}"
        if isinstance(value, dict):
            _check_hyperparam_values(value, f"{name}.")
            continue
        if isinstance(value, (list, tuple)):
            _check_hyperparam_values(dict(enumerate(value)), f"{name}.")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue  # names, schedules: SB3 checks them
        if not math.isfinite(value):
            raise ValueError(
                f"hyperparameter {name} (--params or preset) must be finite, got {value!r}"
            )
        if where or key not in HYPERPARAM_RANGES:
            continue
        lo, hi, lo_in, integer = HYPERPARAM_RANGES[key]
        ok = (value >= lo if lo_in else value > lo) and value <= hi
        if integer and not isinstance(value, int):
            ok = False
        if not ok:
            kind = "an integer" if integer else "a number"
            rng = f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi < math.inf else ')'}"
            raise ValueError(
                f"hyperparameter {name} (--params or preset) must be {kind} in {rng}, got {value!r}"
            )


def _check_hyperparams(algo: str, hyperparams: dict[str, Any]) -> None:
    cls = algo_class(algo)
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self"} - _RESERVED
    unknown = sorted(set(hyperparams) - allowed)
    if unknown:
        raise ValueError(
            f"--params: unknown hyperparameter(s) {unknown} for {algo}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
    _check_hyperparam_values(hyperparams)
    pk = hyperparams.get("policy_kwargs")
    act = pk.get("activation_fn") if isinstance(pk, dict) else None
    if act is not None and act not in ACTIVATIONS:
        raise ValueError(
            f"--params: policy_kwargs.activation_fn must be one of {', '.join(ACTIVATIONS)}, "
            f"got {act!r}"
        )


@dataclass
class TrainConfig:
    """Everything that determines a training run (saved as ``config.yml``).

    Attributes
    ----------
    algo : str
        ``ppo``, ``sac`` or ``td3``.
    scenario : str
        Env scenario preset trained on (``train``, ``nominal``, ``extreme``).
    preset : str
        Name of the hyperparameter preset.
    steps : int
        Total environment steps (over all parallel envs), > 0.
    seed : int
        Seed of every random draw (env, network init, exploration, evaluation).
    n_envs : int
        Parallel training envs, >= 1.
    vec_env : str
        Backend of the training envs, one of :data:`VEC_ENVS` (the same trajectories for
        a seed; ``batched`` is the faster). Saved runs without the key used ``dummy``.
    hyperparams : dict
        Keyword arguments of the SB3 algorithm.
    env : dict
        Keyword arguments of ``gymnasium.make("lanekeep/LaneKeep-v0", scenario=..., **env)``.
    eval_episodes : int
        Episodes of each periodic evaluation (fixed seeds).
    eval_freq : int
        Environment steps between evaluations (and checkpoints).
    eval_scenario : str or None
        Scenario of the periodic evaluation (None: the training scenario).
    eval_env : dict
        Env kwargs of the evaluation, applied over ``env`` (which fixes the observation).
    loop : dict
        The loop loss of margin-aware training (:class:`agents.loop_loss.LoopSpec` fields;
        empty: off). With it, the best model is chosen by the worst disk margin over the
        loop's points among the evaluations that meet the time-domain requirement.
    keep_checkpoints : int
        Periodic checkpoints kept (the newest ones, >= 1; preset key ``keep_checkpoints``,
        default 3); the best model is kept apart in ``best/``.
    """

    algo: str
    scenario: str
    preset: str
    steps: int
    seed: int
    n_envs: int
    hyperparams: dict[str, Any] = field(default_factory=dict)
    env: dict[str, Any] = field(default_factory=dict)
    eval_episodes: int = 5
    eval_freq: int = 5000
    eval_scenario: str | None = None
    eval_env: dict[str, Any] = field(default_factory=dict)
    loop: dict[str, Any] = field(default_factory=dict)
    vec_env: str = "batched"
    keep_checkpoints: int = 3

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"config: unknown key(s) {unknown}; allowed: {sorted(known)}")
        if data.get("algo") not in ALGOS:
            raise ValueError(f"algo {data.get('algo')!r} is not one of {', '.join(ALGOS)}")
        if data.get("vec_env", "dummy") not in VEC_ENVS:
            raise ValueError(f"vec_env {data.get('vec_env')!r} is not one of {', '.join(VEC_ENVS)}")
        return cls(**{"vec_env": "dummy", **data})  # runs saved before vec_env: dummy


def resolve_config(
    *,
    algo: str,
    scenario: str,
    preset: str,
    steps: int | None = None,
    seed: int = 0,
    n_envs: int | None = None,
    vec_env: str | None = None,
    params: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    eval_episodes: int = 5,
    eval_freq: int | None = None,
    eval_scenario: str | None = None,
    eval_env_kwargs: dict[str, Any] | None = None,
) -> TrainConfig:
    """Merge a preset with command-line values and validate the result."""
    base = load_preset(algo, scenario, preset)
    unknown = sorted(
        set(base)
        - {
            "n_envs",
            "vec_env",
            "steps",
            "hyperparams",
            "env",
            "eval",
            "eval_freq",
            "loop",
            "keep_checkpoints",
        }
    )
    if unknown:
        raise ValueError(f"preset {algo}/{preset}: unknown key(s) {unknown}")
    hyper = {**(base.get("hyperparams") or {}), **(params or {})}
    _check_hyperparams(algo, hyper)
    env = {**(base.get("env") or {}), **(env_kwargs or {})}
    ev = base.get("eval") or {}
    if set(ev) - {"scenario", "env"}:
        raise ValueError(f"preset {algo}/{preset}: eval allows the keys scenario, env; got {ev}")
    eval_scenario = eval_scenario if eval_scenario is not None else ev.get("scenario")
    eval_env = {**(ev.get("env") or {}), **(eval_env_kwargs or {})}
    steps = int(steps if steps is not None else base.get("steps", 10000))
    if steps <= 0:
        raise ValueError(f"--steps must be > 0, got {steps}")
    n_envs = int(n_envs if n_envs is not None else base.get("n_envs", 1))
    if n_envs < 1:
        raise ValueError(f"--n-envs must be >= 1, got {n_envs}")
    if n_envs > MAX_N_ENVS:
        raise ValueError(f"--n-envs must be at most {MAX_N_ENVS}, got {n_envs}")
    vec_env = vec_env if vec_env is not None else base.get("vec_env", "batched")
    if vec_env not in VEC_ENVS:
        raise ValueError(f"--vec-env must be one of {', '.join(VEC_ENVS)}, got {vec_env!r}")
    if eval_episodes < 1:
        raise ValueError(f"eval_episodes must be >= 1, got {eval_episodes}")
    if eval_freq is None:
        eval_freq = base.get("eval_freq") or max(1000, min(10000, steps // 5))
    if eval_freq < 1:
        raise ValueError(f"eval_freq must be >= 1, got {eval_freq}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"--seed must be an integer >= 0, got {seed!r}")
    keep = base.get("keep_checkpoints", 3)
    if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
        raise ValueError(
            f"preset {algo}/{preset}: keep_checkpoints must be an integer >= 1, got {keep!r}"
        )
    loop = dict(base.get("loop") or {})
    if loop:
        from .loop_loss import LoopSpec

        if algo not in ("ppo", "sac"):
            raise ValueError(f"preset {algo}/{preset}: the loop loss supports ppo and sac")
        loop = LoopSpec.from_dict(loop).to_dict()  # validated, defaults filled in
    return TrainConfig(
        algo=algo,
        scenario=scenario,
        preset=preset,
        steps=steps,
        seed=seed,
        n_envs=n_envs,
        hyperparams=hyper,
        env=env,
        eval_episodes=eval_episodes,
        eval_freq=int(eval_freq),
        eval_scenario=eval_scenario,
        eval_env=eval_env,
        loop=loop,
        vec_env=vec_env,
        keep_checkpoints=keep,
    )
