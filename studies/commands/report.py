"""``lanekeep report``: the comparison report of learned and classical controllers."""

from __future__ import annotations

import argparse
from pathlib import Path

from studies.commands._args import float_list

HELP = "compare learned policies (run dirs) and classical designs: audit + evaluation report"
DESCRIPTION = (
    "Audit every controller (learned policies through their linearization at the lane centre) "
    "over v x mu x actuator, evaluate all on the same seeded episodes, and write report.md "
    "(with heat maps of phase margin and damping, overlaid loop Bode and pole maps, the "
    "worst episode and a generated summary; with --frontier, the design frontier with "
    "every controller placed on it), report.json and the PNG figures into --out."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "controllers",
        nargs="+",
        metavar="CONTROLLER",
        help="registry names (see `lanekeep controllers`) or training run directories",
    )
    p.add_argument("--out", type=Path, required=True, help="new or empty output directory")
    p.add_argument("--scenario", default="nominal", help="evaluation scenario (default nominal)")
    p.add_argument("--episodes", type=int, default=20, help="evaluation episodes (default 20)")
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i (default 0)")
    p.add_argument(
        "--eval-v",
        dest="eval_v",
        type=float,
        default=None,
        help="fix the evaluation speed [m/s] (default: the scenario's range)",
    )
    p.add_argument("--v", type=float_list, default=None, help="audit speeds [m/s], e.g. 10,20,40")
    p.add_argument("--mu", type=float_list, default=None, help="audit adhesions in [0.05, 1]")
    p.add_argument(
        "--actuator-hz",
        dest="actuator_hz",
        type=float_list,
        default=None,
        help="audit actuator bandwidths [Hz]",
    )
    p.add_argument(
        "--focus",
        type=float_list,
        default=[40.0, 0.5, 5.0],
        help="v,mu,actuator_hz of the overlaid figures and validity (default 40,0.5,5)",
    )
    p.add_argument(
        "--no-margins",
        dest="margins",
        action="store_false",
        help="skip the margins measured in the env (section 'linear audit vs measured')",
    )
    p.add_argument(
        "--crosscheck",
        action="store_true",
        help="add the cross-check on highway-env's nonlinear vehicle (lanekeep crosscheck)",
    )
    p.add_argument(
        "--frontier",
        default=None,
        metavar="DIR",
        help="an output directory of `lanekeep frontier`: add its fronts, with these "
        "controllers placed on them (section 'Design frontier')",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")


def run(args: argparse.Namespace) -> int:
    import torch

    from studies.audit import DEFAULT_ACTUATOR_HZ, DEFAULT_MU, DEFAULT_V
    from studies.compare import compare, summary_lines, write_comparison
    from studies.output import check_new_output_dir

    check_new_output_dir(args.out)  # before the work, not after it
    torch.set_num_threads(1)  # small MLP policies: one thread is fastest, and no oversubscription
    if len(args.focus) != 3:
        raise ValueError("--focus: expected three numbers v,mu,actuator_hz")
    if args.eval_v is not None:
        from lanekeep_env.params import check_v

        check_v(args.eval_v, "--eval-v (evaluation speed)")
    overrides = {} if args.eval_v is None else {"v_range": (args.eval_v, args.eval_v)}
    cmp = compare(
        args.controllers,
        scenario=args.scenario,
        episodes=args.episodes,
        seed=args.seed,
        v=args.v or DEFAULT_V,
        mu=args.mu or DEFAULT_MU,
        actuator_hz=args.actuator_hz or DEFAULT_ACTUATOR_HZ,
        focus=tuple(args.focus),
        eval_overrides=overrides,
        progress=not args.quiet,
        margins=args.margins,
        crosscheck=args.crosscheck,
        frontier=args.frontier,
    )
    out = write_comparison(cmp, args.out)
    for line in summary_lines(cmp):
        print("-", line.replace("**", ""))
    print(f"report: {out / 'report.md'}")
    return 0
