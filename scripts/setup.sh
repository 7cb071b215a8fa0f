#!/usr/bin/env bash
# Create (or update) the project's virtual environment in .venv and install lanekeep into it
# in editable mode with its test extras, using the pinned versions in constraints.txt.
# Running it twice is harmless: an existing .venv is reused and pip skips what is installed.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3}"
if ! "$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
    echo "lanekeep needs Python >= 3.11; '$PYTHON' is $("$PYTHON" --version 2>&1)" >&2
    exit 1
fi
if [ ! -x .venv/bin/python ]; then
    echo "[setup] creating .venv with $("$PYTHON" --version)"
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
echo "[setup] installing lanekeep and pinned dependencies (torch 2.13.0 CPU build)"
.venv/bin/python -m pip install --quiet -c constraints.txt -e '.[test]'
# The env's numba kernel is compiled on first use and cached next to it (lanekeep_env/
# __pycache__); compiling it here, once, spares the first env of every later process
# (and each test worker) about 20 s. Nothing happens when the cache is current.
echo "[setup] compiling the env kernel (numba cache; about 20 s the first time)"
.venv/bin/python -c 'import numpy as np, gymnasium as gym, lanekeep_env
env = gym.make("lanekeep/LaneKeep-v0"); env.reset(seed=0); env.step(np.zeros(1, np.float32))
venv = gym.make_vec("lanekeep/LaneKeep-v0", num_envs=2, vectorization_mode="vector_entry_point")
venv.reset(seed=0); venv.step(np.zeros((2, 1)))'
echo "[setup] done: $(.venv/bin/python -c 'import control, gymnasium, stable_baselines3, torch; print(f"control {control.__version__}, gymnasium {gymnasium.__version__}, sb3 {stable_baselines3.__version__}, torch {torch.__version__}")')"
