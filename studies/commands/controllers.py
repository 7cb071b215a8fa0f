"""``lanekeep controllers``: the registered steering controllers."""

from __future__ import annotations

import argparse
import json

HELP = "list the registered steering controllers (name, sensors, geometry, description)"
DESCRIPTION = (
    "List the controllers of the registry (classical designs of section 4 of the paper and "
    "LQG): name, the signals each reads, the sensor geometry it requires (d_S ahead of, "
    "d_T behind the CG [m]; 'any' if it works with the env's) and a one-line description."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON list instead of text")


def controller_table() -> list[dict]:
    """One dict per registered controller: name, description, sensors, geometry."""
    from classical.registry import get_controller, list_controllers

    rows = []
    for name, desc in list_controllers().items():
        c = get_controller(name)
        g = c.required_geometry
        rows.append(
            {
                "name": name,
                "description": desc,
                "sensors": list(c.inputs),
                "geometry": None if g is None else {"d_s": g.d_s, "d_t": g.d_t},
            }
        )
    return rows


def run(args: argparse.Namespace) -> int:
    rows = controller_table()
    if args.json:
        print(json.dumps(rows))
        return 0
    for r in rows:
        g = r["geometry"]
        geo = "any" if g is None else f"d_S={g['d_s']:g} m, d_T={g['d_t']:g} m"
        print(f"{r['name']:<15} {r['description']}")
        print(f"{'':<15} sensors: {', '.join(r['sensors'])}; geometry: {geo}")
    return 0
