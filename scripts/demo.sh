#!/usr/bin/env bash
# The main job: set up, train a margin-aware PPO steering policy (the robust preset: the loop
# loss of agents/loop_loss.py in its actor loss), and write the comparison report against the
# paper's classical designs and LQG (audit, evaluation, margins measured in the env) into
# runs/demo/report.
# Each run starts afresh in runs/demo (its previous contents are removed).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
rm -rf runs/demo
mkdir -p runs/demo
.venv/bin/lanekeep train --algo ppo --preset robust --seed 0 --out runs/demo/ppo_robust
.venv/bin/lanekeep report runs/demo/ppo_robust case1 case2 vla3 lqg --eval-v 40 --out runs/demo/report
echo "open runs/demo/report/report.html (or report.md)"
