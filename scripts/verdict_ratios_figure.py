"""Worst ratio of every verdict over the audit grid, per controller: a figure and its JSON.

    .venv/bin/python scripts/verdict_ratios_figure.py OUT_STEM CONTROLLER...

writes ``OUT_STEM.png`` and ``OUT_STEM.json`` (the ratios, the command, the versions). A
ratio is a verdict's value over its limit, >= 1 when the verdict passes
(:func:`studies.frontier.audit_ratios`); the grid is the design grid, v = 40 m/s x mu
0.5-1 x actuator 5 and 10 Hz.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from agents.provenance import versions
    from studies.audit import VERDICT_SETS
    from studies.frontier import place

    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    stem, controllers = Path(argv[0]), argv[1:]
    placed = place(controllers, "paper", "H_bound", "rest")
    names = [n for n in VERDICT_SETS["paper"] if n != "stable"]
    names += [n for n in VERDICT_SETS["project"] if n not in names and n != "stable"]
    fig, ax = plt.subplots(figsize=(10, 4.8))
    width = 0.8 / len(controllers)
    x = np.arange(len(names))
    for i, c in enumerate(controllers):
        r = [min(placed[c]["per_verdict"][n], 3.0) for n in names]
        ax.bar(x + (i - (len(controllers) - 1) / 2) * width, r, width, label=Path(c).stem)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(x, names, rotation=40, ha="right", fontsize=8)
    ax.set_ylabel("worst ratio over the 12 points (>= 1 passes)")
    ax.set_title(
        "Every verdict's worst ratio, v = 40 m/s, mu 0.5-1, actuator 5 and 10 Hz (drawn at most 3)"
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    stem.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(stem.with_suffix(".png"), dpi=110)
    data = {
        "command": "python scripts/verdict_ratios_figure.py " + " ".join(argv),
        "ratios": {c: placed[c]["per_verdict"] for c in controllers},
        "versions": versions(),
    }
    stem.with_suffix(".json").write_text(json.dumps(data, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
