"""The sweep spec: every kind of bad input is refused with its key named, before anything
runs (the CLI exits 2 with one line and creates nothing)."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from studies.cli import main
from studies.sweep_spec import TOP_KEYS, load_spec, parse_spec

GOOD = {
    "algos": ["ppo", "sac"],
    "presets": ["small"],
    "seeds": [0, 1, 2],
    "steps": 20000,
    "classical": ["lqg", "vla1"],
    "evaluation": {"scenario": "nominal", "episodes": 5, "seed": 0},
    "audit": {"v": [40], "mu": [0.5, 1.0], "actuator_hz": [5, 10]},
}


def _with(path: str, value, base=GOOD) -> dict:
    """``base`` with the dotted key ``path`` set to ``value`` (``...`` deletes it)."""
    data = copy.deepcopy(base)
    *parents, last = path.split(".")
    node = data
    for p in parents:
        node = node.setdefault(p, {})
    if value is ...:
        node.pop(last)
    else:
        node[last] = value
    return data


def test_good_spec_and_its_cells() -> None:
    spec = parse_spec(GOOD)
    cells = spec.cells()
    assert [c.id for c in cells[:2]] == ["classical-lqg", "classical-vla1"]
    learned = cells[2:]
    assert len(learned) == 2 * 1 * 1 * 3
    assert learned[0].id == "ppo-small-train-seed0" and learned[-1].id == "sac-small-train-seed2"
    assert {c.name for c in learned} == {"ppo/small/train", "sac/small/train"}
    assert spec.train_config(learned[4]).steps == 20000 and spec.train_config(learned[4]).seed == 1
    assert spec.audit == {"v": (40.0,), "mu": (0.5, 1.0), "actuator_hz": (5.0, 10.0)}
    assert parse_spec(spec.to_dict()) == spec  # what DIR/spec.yml holds round-trips


def test_defaults() -> None:
    data = _with("steps", ...)
    data = _with("audit", ..., data)
    data["evaluation"] = {}
    spec = parse_spec(data)
    assert spec.steps is None and spec.scenarios == ("train",) and spec.env == {}
    assert spec.evaluation == {"scenario": "nominal", "episodes": 20, "seed": 0, "env": {}}
    assert len(spec.audit["v"]) > 1


BAD = [
    # (dotted key, value, words the message must contain)
    ("algos", [], "'algos'"),
    ("algos", "ppo", "'algos'"),
    ("algos", ["ppo", "dqn"], "unknown algorithm 'dqn'"),
    ("algos", ["ppo", "ppo"], "duplicate"),
    ("algos", [3], "'algos'"),
    ("presets", ["nonexistent"], "nonexistent"),
    ("presets", [], "'presets'"),
    ("seeds", [], "'seeds'"),
    ("seeds", [-1], "'seeds'"),
    ("seeds", [1.5], "'seeds'"),
    ("seeds", [True], "'seeds'"),
    ("seeds", [1, 1], "duplicate seeds"),
    ("seeds", 3, "'seeds'"),
    ("steps", 0, "'steps'"),
    ("steps", -5, "'steps'"),
    ("steps", "many", "'steps'"),
    ("steps", 1e4, "'steps'"),
    ("scenarios", ["mars"], "unknown scenario 'mars'"),
    ("scenarios", [], "'scenarios'"),
    ("env", ["v:40"], "'env'"),
    ("env", {"no_such_kwarg": 1}, "no_such_kwarg"),
    ("env", {"v_range": [-10, 40]}, "v_range"),
    ("classical", ["nope"], "unknown design 'nope'"),
    ("classical", "lqg", "'classical'"),
    ("evaluation", [1], "'evaluation'"),
    ("evaluation.episodes", 0, "'evaluation.episodes'"),
    ("evaluation.episodes", 2.5, "'evaluation.episodes'"),
    ("evaluation.seed", -1, "'evaluation.seed'"),
    ("evaluation.scenario", "mars", "'evaluation.scenario'"),
    ("evaluation.env", {"mu_range": [0.5, 2.0]}, "mu_range"),
    ("evaluation.extra", 1, "unknown key(s) ['extra']"),
    ("audit.v", [-40], "'audit'"),
    ("audit.v", [], "'audit.v'"),
    ("audit.mu", [0.5, 1.5], "mu"),
    ("audit.mu", [float("nan")], "'audit.mu'"),
    ("audit.actuator_hz", [0], "actuator_hz"),
    ("audit.actuator_hz", ["5"], "'audit.actuator_hz'"),
    ("audit.tau", [1], "unknown key(s) ['tau']"),
    ("audit", [40], "'audit'"),
    ("unknown_top", 1, "unknown key(s) ['unknown_top']"),
]


@pytest.mark.parametrize(("key", "value", "words"), BAD, ids=[f"{k}={v!r}" for k, v, _ in BAD])
def test_bad_values_are_refused_with_the_key_named(key, value, words) -> None:
    with pytest.raises(ValueError) as exc:
        parse_spec(_with(key, value))
    assert words in str(exc.value)


@pytest.mark.parametrize("key", [k for k, required in TOP_KEYS.items() if required])
def test_missing_required_key(key: str) -> None:
    with pytest.raises(ValueError, match=rf"missing key\(s\) \['{key}'\]"):
        parse_spec(_with(key, ...))


@pytest.mark.parametrize("data", [None, [1, 2], "algos: [ppo]", 3])
def test_not_a_mapping(data) -> None:
    with pytest.raises(ValueError, match="expected a YAML mapping"):
        parse_spec(data)


def test_files(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_spec(tmp_path / "none.yml")
    bad = tmp_path / "bad.yml"
    bad.write_text("algos: [ppo\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_spec(bad)
    binary = tmp_path / "bin.yml"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(ValueError, match="SPEC"):
        load_spec(binary)


@pytest.mark.parametrize(
    "extra",
    [
        [],
        ["--workers", "0"],
        ["--workers", "64"],
        ["--address", "auto"],
        ["--bootstrap-reps", "10"],
    ],
)
def test_cli_refuses_before_anything_is_written(tmp_path: Path, capsys, extra) -> None:
    spec = tmp_path / "spec.yml"
    spec.write_text(yaml.safe_dump(_with("seeds", [0, 0]) if not extra else GOOD))
    out = tmp_path / "sweep"
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lanekeep sweep: error:")
    assert not out.exists()


def test_cli_unknown_backend_is_a_usage_error(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "s.yml", "--out", str(tmp_path / "o"), "--backend", "slurm"])
    assert exc.value.code == 2
