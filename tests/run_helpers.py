"""Shared pieces of the training tests: a short PPO command line and a directory snapshot."""

from __future__ import annotations

import hashlib
from pathlib import Path

#: episodes of 200 steps (4 s), so that evaluations stay cheap
SHORT_ENV = ["episode_steps:200", "event_time_range:[0.5, 3.0]"]
#: a 2048-step PPO run (2 envs, evaluations at 1024 and 2048); append ``--out DIR``
PPO_ARGS = [
    "train",
    "--algo",
    "ppo",
    "--scenario",
    "nominal",
    "--preset",
    "small",
    "--steps",
    "2048",
    "--seed",
    "3",
    "--n-envs",
    "2",
    "--eval-freq",
    "1024",
    "--eval-episodes",
    "2",
    "--no-progress",
    "--env-kwargs",
    *SHORT_ENV,
]


def snapshot(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file below ``root``."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(Path(root).rglob("*"))
        if p.is_file()
    }
