"""``lanekeep design``: the best linear law of a fixed structure, optimized directly
against the audit's verdicts (no reinforcement learning)."""

from __future__ import annotations

import argparse
import json
import sys
import time

HELP = "optimize a fixed-structure linear law directly against a verdict set (no RL)"
DESCRIPTION = (
    "Optimize the gains of a linear law delta = K o on a fixed observation (the robust "
    "presets' linear actor, a longer history, or with integral action) to maximize the "
    "worst, over the grid (default v = 40 m/s x mu 0.5-1 x actuator 5, 10 Hz) and over the "
    "verdicts of a set (paper or project), of each verdict's ratio to its limit (>= 1 "
    "passes). Sequential linear programming with autograd gradients through the sampled "
    "loop, from --starts random stabilized starts. Writes the best law as an LTI file (OUT, "
    "a new *.json) that audit, evaluate, margins and report accept, with its structure, "
    "set, starts, seed and versions in its provenance, then audits it over the grid. "
    "Definitions: agents/direct_design.py."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from agents.direct_design import STRUCTURES

    p.add_argument("out", metavar="OUT", help="the LTI file to write (a new path ending .json)")
    p.add_argument(
        "--structure",
        default="linear_actor",
        choices=sorted(STRUCTURES),
        help="controller structure (default linear_actor: the robust presets')",
    )
    p.add_argument(
        "--set",
        dest="set_name",
        default="paper",
        choices=("paper", "project"),
        help="the verdict set scored (default paper)",
    )
    p.add_argument("--starts", type=int, default=6, help="random starts, >= 1 (default 6)")
    p.add_argument(
        "--iterations",
        type=int,
        default=150,
        help="most optimizer steps per start, >= 1 (default 150)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the starts, >= 0 (default 0)")
    p.add_argument(
        "--screen",
        type=int,
        default=None,
        help="run every start this many steps first, then only the --keep best "
        "to --iterations (default: every start to --iterations)",
    )
    p.add_argument(
        "--keep", type=int, default=4, help="starts continued after --screen, >= 1 (default 4)"
    )
    p.add_argument(
        "--method",
        default="slp",
        choices=("slp", "cma"),
        help="slp: sequential linear programming from each start; cma: CMA-ES "
        "from each start first (--popsize, --fevals), then slp",
    )
    p.add_argument("--popsize", type=int, default=16, help="CMA-ES laws per generation")
    p.add_argument(
        "--fevals", type=int, default=8000, help="CMA-ES evaluations per start (default 8000)"
    )
    p.add_argument(
        "--restarts",
        type=int,
        default=0,
        help="CMA-ES runs after the first, each from the best law so far (default 0)",
    )
    p.add_argument(
        "--init",
        default="",
        help="LTI files written by `lanekeep design` (comma-separated) whose laws are starts "
        "too, before the random ones (--starts may then be 0)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes scoring each CMA-ES generation (default 1; the result "
        "does not depend on it)",
    )
    p.add_argument(
        "--without",
        default="",
        help="verdicts of the set to leave out, comma-separated (to find the binding ones)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")


def run(args: argparse.Namespace) -> int:
    from agents.direct_design import STRUCTURES, controller_lti, design, read_design_laws
    from agents.provenance import versions
    from classical.lti_file import load_lti_controller, lti_json, write_lti_controller
    from studies.audit import VERDICT_SETS, audit_grid
    from studies.output import check_writable

    if not args.out.endswith(".json"):
        raise ValueError(f"OUT must end in .json, got {args.out!r}")
    out = check_writable(args.out, "OUT")
    if out.exists():
        raise ValueError(f"OUT {out}: exists; choose a new file name")
    without = tuple(x.strip() for x in args.without.split(",") if x.strip())
    st = STRUCTURES[args.structure]
    laws = read_design_laws(args.init)
    other = sorted(set(laws) - {st.name})
    if other:
        raise ValueError(f"--init: laws of the structure(s) {other}, not {st.name}")
    init = laws.get(st.name, [])
    t0 = time.perf_counter()

    def progress(i: int, n: int, best: float) -> None:
        if not args.no_progress:
            print(
                f"design: run {i}/{n}, best worst ratio {best:.4f} "
                f"({time.perf_counter() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )

    last = [0.0]

    def cma_progress(i: int, n: int, best: float) -> None:  # every 30 s at most
        now = time.perf_counter() - t0
        if not args.no_progress and now - last[0] >= 30.0:
            last[0] = now
            print(
                f"design: CMA-ES start {i}, {n} evaluations, best {best:.4f} ({now:.0f} s)",
                file=sys.stderr,
                flush=True,
            )

    res = design(
        st,
        args.set_name,
        starts=args.starts,
        iterations=args.iterations,
        seed=args.seed,
        without=without,
        screen=args.screen,
        keep=args.keep,
        method=args.method,
        popsize=args.popsize,
        fevals=args.fevals,
        restarts=args.restarts,
        workers=args.workers,
        init=init,
        progress=progress,
        cma_progress=cma_progress,
    )
    K = controller_lti(st, res.K)
    provenance = {
        "method": "lanekeep design: "
        + ("CMA-ES, then " if args.method == "cma" else "")
        + "sequential linear programming on the worst verdict ratio",
        "command": "lanekeep " + " ".join(sys.argv[1:]) if sys.argv else "",
        "design": res.to_json(),
        "without": list(without),
        "versions": versions(),
    }
    data = lti_json(
        f"design-{st.name}-{args.set_name}",
        K,
        geometry=st.geometry,
        description=f"direct design of {st.name} for the {args.set_name} set "
        f"(worst ratio {res.worst_ratio:.3f})",
        provenance=provenance,
    )
    write_lti_controller(out, data)
    grid = audit_grid(
        load_lti_controller(out),
        sorted({p[0] for p in res.points}),
        sorted({p[1] for p in res.points}),
        sorted({p[2] for p in res.points}),
    )
    summary = grid.summary()
    if args.json:
        print(
            json.dumps(
                {"file": str(out), "design": res.to_json(), "audit": summary}, allow_nan=False
            )
        )
        return 0
    print(
        f"direct design of {st.name} for the {args.set_name} set: {res.n_starts} starts, "
        f"{res.runtime_s:.0f} s; worst ratio {res.worst_ratio:.4f} (>= 1: every verdict "
        f"passes at every point)"
    )
    scored = set(VERDICT_SETS[args.set_name]) - set(without)
    for name, r in res.per_verdict().items():
        mark = "" if name in scored else "  (not scored)"
        print(f"  {name:20s} {r:8.4f}{mark}")
    n = len(grid.points)
    print(
        "audit of the written law: "
        + ", ".join(f"set {k} {summary[k]['passed']}/{n}" for k in VERDICT_SETS)
    )
    print(f"written: {out}")
    return 0
