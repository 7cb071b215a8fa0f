"""``lanekeep frontier``: the design frontier of fixed controller structures, with every
given controller placed on it."""

from __future__ import annotations

import argparse
import sys
import time

from studies.commands._args import float_list

HELP = "trace what a controller structure can reach: one verdict fixed, the rest maximized"
DESCRIPTION = (
    "For each structure, fix the worst ratio of the verdict X over the grid (v = 40 m/s x "
    "mu 0.5-1 x actuator 5, 10 Hz) at each of --levels and maximize the worst ratio of Y "
    "(one other verdict, or 'rest': every other verdict of the set); ratios are each "
    "verdict's value over its limit (>= 1 passes). Epsilon-constraint method, each level "
    "started from the one before, the first from --starts random laws. The controllers "
    "given with --place (registered names, run directories, LTI files) are audited and "
    "placed on the figure. Writes frontier.png, frontier.json and report.md into the new "
    "directory OUT. Definitions: studies/frontier.py."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", metavar="OUT", help="new output directory")
    p.add_argument(
        "--structures",
        default="linear_actor",
        help="comma-separated structures (see `lanekeep design --help`)",
    )
    p.add_argument("--set", dest="set_name", default="paper", choices=("paper", "project"))
    p.add_argument("--x", default="H_bound", help="the verdict fixed at each level")
    p.add_argument("--y", default="rest", help="the verdict maximized, or 'rest'")
    p.add_argument(
        "--levels",
        type=float_list,
        default=[0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0],
        help="levels of the worst X ratio, comma-separated, each > 0",
    )
    p.add_argument("--starts", type=int, default=2, help="random starts at the first level")
    p.add_argument(
        "--every-level",
        action="store_true",
        help="--starts new random starts at every level, not only the first",
    )
    p.add_argument(
        "--screen",
        type=int,
        default=None,
        help="run every start of a level this many steps first, then only the "
        "--keep best to --iterations",
    )
    p.add_argument("--keep", type=int, default=4, help="starts continued after --screen")
    p.add_argument("--seed", type=int, default=0, help="seed of the starts, >= 0")
    p.add_argument("--iterations", type=int, default=80, help="most steps per level")
    p.add_argument(
        "--place",
        default="case1,case2,vla1,vla2,vla3,zeromod,lqg",
        help="controllers to place, comma-separated ('' for none)",
    )
    p.add_argument(
        "--init",
        default="",
        help="LTI files written by `lanekeep design` whose laws the first level "
        "also starts from, comma-separated",
    )
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from agents.direct_design import STRUCTURES, read_design_laws
    from agents.provenance import versions
    from studies.frontier import place, trace_front, write_frontier
    from studies.output import check_new_output_dir

    check_new_output_dir(args.out)
    structures = [s.strip() for s in args.structures.split(",") if s.strip()]
    bad = [s for s in structures if s not in STRUCTURES]
    if bad or not structures:
        raise ValueError(f"--structures: unknown {bad}; known: {sorted(STRUCTURES)}")
    if isinstance(args.seed, int) and args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not args.no_progress:
            print(f"frontier: {msg}", file=sys.stderr, flush=True)

    inits = read_design_laws(args.init)
    fronts = [
        trace_front(
            s,
            args.set_name,
            args.x,
            args.y,
            levels=args.levels,
            starts=args.starts,
            seed=args.seed,
            iterations=args.iterations,
            init=inits.get(s, ()),
            every_level=args.every_level,
            screen=args.screen,
            keep=args.keep,
            progress=say,
        )
        for s in structures
    ]
    controllers = [c.strip() for c in args.place.split(",") if c.strip()]
    say(f"placing {len(controllers)} controllers")
    placed = place(controllers, args.set_name, args.x, args.y)
    prov = {
        "command": "lanekeep " + " ".join(sys.argv[1:]),
        "seed": args.seed,
        "starts": args.starts,
        "every_level": args.every_level,
        "screen": args.screen,
        "keep": args.keep,
        "runtime_s": time.perf_counter() - t0,
        "versions": versions(),
    }
    out = write_frontier(args.out, fronts, placed, prov)
    for f in fronts:
        pts = ", ".join(f"{p.x:.2f}->{p.y:.2f}" for p in f.points)
        print(
            f"{f.structure}: worst {f.x} -> worst {f.y}: {pts}"
            + (f"; not reached: {f.unreachable[0]:g}" if f.unreachable else "")
        )
    print(f"report: {out}/report.md")
    return 0
