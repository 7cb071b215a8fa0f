"""``lanekeep evaluate``: paired evaluation of controllers on the same seeded episodes."""

from __future__ import annotations

import argparse
import json

HELP = "run controllers on the same seeded env episodes and tabulate peak |dy_S|, comfort, ..."
DESCRIPTION = (
    "Run every CONTROLLER (registered name or learned-policy run directory) on the same "
    "episodes of the env (episode i: reset(seed = SEED + i) for each controller, each with "
    "its own declared sensor geometry; road, speed, adhesion, actuator and noise identical). "
    "Prints a table: pass rate (peak |dy_S| <= 0.15 m nominal/train, 0.3 m extreme, and no "
    "lane departure), failure rate, mean and CVaR of peak |dy_S|, RMS dy_S, peak |dy_CG|, "
    "RMS/peak lateral acceleration ay_S, peak jerk, the ISO 11270 comfort metrics (peak "
    "ay_S <= 3 m/s^2, jerk averaged over 0.5 s <= 5 m/s^3, with pass rates), RMS steering "
    "rate, 5-10 Hz content of ay_S, saturation and rate-limited steps. --out DIR writes "
    "report.md, evaluation.json and worst-episode plots. "
    "Definitions: studies/evaluate.py."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "controllers",
        metavar="CONTROLLER",
        nargs="+",
        help="registered controller name (see `lanekeep controllers`) or a run directory",
    )
    p.add_argument(
        "--scenario",
        default="nominal",
        help="env scenario preset: nominal, extreme or train (default nominal)",
    )
    p.add_argument("--episodes", type=int, default=20, help="number of episodes, >= 1 (default 20)")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of episode 0, >= 0; episode i uses SEED + i"
    )
    p.add_argument(
        "--cvar-alpha",
        dest="cvar_alpha",
        type=float,
        default=0.1,
        help="tail fraction of the CVaR, in (0, 1] (default 0.1: mean of the worst 10 %%)",
    )
    p.add_argument(
        "--env-kwargs",
        dest="env_kwargs",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="scenario fields over the preset, as for `lanekeep train` (e.g. v_range:[40,40])",
    )
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument("--out", metavar="DIR", default=None, help="write the report into DIR (new)")


def run(args: argparse.Namespace) -> int:

    from agents.config import parse_overrides
    from studies.evaluate import evaluate
    from studies.evaluate_report import summary_table
    from studies.resolve import resolve_controller

    if args.out is not None:
        from studies.output import check_new_output_dir

        check_new_output_dir(args.out)
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    overrides = parse_overrides(args.env_kwargs, "--env-kwargs")
    controllers = [resolve_controller(spec) for spec in args.controllers]
    result = evaluate(
        controllers,
        args.scenario,
        args.episodes,
        args.seed,
        cvar_alpha=args.cvar_alpha,
        progress=args.progress,
        **overrides,
    )
    if args.out:
        from studies.evaluate_report import write_report

        write_report(result, controllers, args.out)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        sc = result.scenario
        print(
            f"scenario {sc.name}: {result.episodes} episodes, seeds {result.seed}.."
            f"{result.seed + result.episodes - 1}; pass: peak |dy_S| <= {result.dy_limit_m} m "
            f"and no lane departure (front bumper beyond {sc.lane_margin} m); means over episodes, "
            f"CVaR alpha {result.cvar_alpha}"
        )
        print(summary_table(result, "text"), end="")
        if args.out:
            print(f"report: {args.out}/report.md")
    return 0
