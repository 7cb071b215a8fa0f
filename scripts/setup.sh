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
echo "[setup] done: $(.venv/bin/python -c 'import control, gymnasium, stable_baselines3, torch; print(f"control {control.__version__}, gymnasium {gymnasium.__version__}, sb3 {stable_baselines3.__version__}, torch {torch.__version__}")')"
