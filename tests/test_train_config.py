"""Training configuration: presets, overrides and their errors (no training here)."""

from __future__ import annotations

import pytest

from agents.config import TrainConfig, load_preset, parse_overrides, resolve_config


def test_presets_ship_for_every_algo() -> None:
    for algo in ("ppo", "sac", "td3"):
        for preset in ("small", "reference"):
            p = load_preset(algo, "train", preset)
            assert p["steps"] > 0 and isinstance(p["hyperparams"], dict)


def test_overrides_are_parsed_as_yaml() -> None:
    out = parse_overrides(["learning_rate:1e-3", "policy_kwargs:{net_arch: [8, 8]}"], "--params")
    assert out == {"learning_rate": 1e-3, "policy_kwargs": {"net_arch": [8, 8]}}


def test_resolve_merges_preset_and_overrides() -> None:
    cfg = resolve_config(
        algo="ppo",
        scenario="train",
        preset="small",
        steps=2048,
        seed=3,
        params={"learning_rate": 1e-3},
        env_kwargs={"v": 30.0},
    )
    assert cfg.hyperparams["learning_rate"] == 1e-3
    assert (
        cfg.hyperparams["n_steps"] == load_preset("ppo", "train", "small")["hyperparams"]["n_steps"]
    )
    assert cfg.env["v"] == 30.0
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


#: The message of a hyperparameter value check: name, then what it must be.
HP = r"hyperparameter {} \(--params or preset\) must be {}"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"algo": "dqn"}, "--algo"),
        ({"preset": "huge"}, "--preset"),
        ({"steps": 0}, "--steps"),
        ({"n_envs": 0}, "--n-envs"),
        ({"vec_env": "subproc"}, "--vec-env"),
        ({"params": {"learning_rat": 1e-3}}, "learning_rat"),
        ({"params": {"seed": 1}}, "seed"),
        ({"seed": -5}, "--seed"),
        ({"n_envs": 16385}, "--n-envs must be at most 16384"),
        # values SB3 takes without a word (or fails on halfway through training)
        ({"params": {"gamma": 1.5}}, HP.format("gamma", r"a number in \[0, 1\], got 1.5")),
        ({"params": {"gae_lambda": -0.1}}, HP.format("gae_lambda", r"a number in \[0, 1\]")),
        ({"params": {"learning_rate": 0}}, HP.format("learning_rate", r"a number in \(0, inf\)")),
        ({"params": {"clip_range": -1}}, "clip_range"),
        ({"params": {"n_epochs": 0}}, HP.format("n_epochs", r"an integer in \[1, inf\)")),
        ({"params": {"n_epochs": 1e1}}, HP.format("n_epochs", r"an integer .*, got 10.0")),
        ({"params": {"batch_size": 64.5}}, HP.format("batch_size", "an integer")),
        ({"params": {"ent_coef": float("nan")}}, HP.format("ent_coef", "finite")),
        (
            {"params": {"policy_kwargs": {"log_std_init": float("inf")}}},
            HP.format(r"policy_kwargs\.log_std_init", "finite"),
        ),
        (
            {"params": {"policy_kwargs": {"net_arch": [64, float("nan")]}}},
            HP.format(r"policy_kwargs\.net_arch\.1", "finite"),
        ),
    ],
)
def test_bad_input_names_the_parameter(kwargs: dict, match: str) -> None:
    base = {"algo": "ppo", "scenario": "train", "preset": "small"}
    with pytest.raises(ValueError, match=match):
        resolve_config(**{**base, **kwargs})


@pytest.mark.parametrize("item", ["novalue", ":3", "a:[1,"])
def test_bad_override_syntax(item: str) -> None:
    with pytest.raises(ValueError, match="--params"):
        parse_overrides([item], "--params")


def test_unknown_config_key_in_saved_run() -> None:
    cfg = resolve_config(algo="sac", scenario="train", preset="small")
    data = cfg.to_dict() | {"colour": "red"}
    with pytest.raises(ValueError, match="colour"):
        TrainConfig.from_dict(data)


def test_vec_env_default_and_saved_runs_without_it() -> None:
    cfg = resolve_config(algo="ppo", scenario="train", preset="small")
    assert cfg.vec_env == "batched"
    dummy = resolve_config(algo="ppo", scenario="train", preset="small", vec_env="dummy")
    assert dummy.vec_env == "dummy"
    old = cfg.to_dict()
    del old["vec_env"]  # a config.yml written before the key existed: DummyVecEnv
    assert TrainConfig.from_dict(old).vec_env == "dummy"


def test_activation_by_name_becomes_the_torch_class() -> None:
    import torch.nn as nn

    from agents.config import sb3_hyperparams

    cfg = resolve_config(
        algo="sac",
        scenario="train",
        preset="small",
        params={"policy_kwargs": {"net_arch": [8], "activation_fn": "tanh"}},
    )
    assert cfg.hyperparams["policy_kwargs"]["activation_fn"] == "tanh"  # YAML keeps the name
    kw = sb3_hyperparams(cfg.hyperparams)
    assert kw["policy_kwargs"]["activation_fn"] is nn.Tanh
    assert kw["policy_kwargs"]["net_arch"] == [8]
    with pytest.raises(ValueError, match="activation_fn"):
        resolve_config(
            algo="sac",
            scenario="train",
            preset="small",
            params={"policy_kwargs": {"activation_fn": "sigmoid"}},
        )


def test_every_shipped_preset_passes_the_value_checks() -> None:
    from agents.config import _preset_file

    names = {algo: list(_preset_file(algo)["default"]) for algo in ("ppo", "sac", "td3")}
    assert "robust" in names["ppo"] and "reference" in names["sac"]
    for algo, presets in names.items():
        for preset in presets:
            resolve_config(algo=algo, scenario="train", preset=preset)


def test_steps_rounded_up_to_whole_rollouts_is_said(tmp_path, capsys) -> None:
    """SB3 trains whole rollouts: --steps 100 with 2 envs x n_steps 64 trains 128 steps,
    and the CLI says so."""
    import json

    from studies.cli import main

    out = tmp_path / "run"
    args = [
        "train",
        "--steps",
        "100",
        "--n-envs",
        "2",
        "--params",
        "n_steps:64",
        "batch_size:64",
        "--eval-episodes",
        "1",
        "--no-progress",
        "--out",
        str(out),
        "--env-kwargs",
        "episode_steps:100",
        "event_time_range:[0.5, 1.5]",
    ]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "collects 128 env steps at a time" in err and "trains to 128 steps" in err, err
    assert json.loads((out / "summary.json").read_text())["steps"] == 128
