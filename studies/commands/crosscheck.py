"""``lanekeep crosscheck``: controllers on the linear env and on highway-env's nonlinear car."""

from __future__ import annotations

import argparse

HELP = "run controllers on the same seeded episodes of the linear env and of highway-env"
DESCRIPTION = (
    "Run every CONTROLLER (registered name or learned-policy run directory) on the same "
    "seeded episodes of lanekeep/LaneKeep-v0 (the linear model) and "
    "lanekeep/LaneKeepHighway-v0 (the Table 1 car as highway-env's nonlinear "
    "BicycleVehicle) and tabulate peak and RMS |dy_S|, lane departures, pass rate and peak "
    "lateral acceleration on both, with their difference. --sweep adds where the linear "
    "model stops holding (curvature- and steering-step amplitude at v = 10, 20, 40 m/s). "
    "--out DIR writes report.md, crosscheck.json and the figures. Definitions: "
    "studies/crosscheck.py."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "controllers",
        metavar="CONTROLLER",
        nargs="+",
        help="registered controller name (see `lanekeep controllers`) or a run directory",
    )
    p.add_argument("--scenario", default="nominal", help="scenario preset (default nominal)")
    p.add_argument("--episodes", type=int, default=20, help="number of episodes, >= 1 (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of episode 0, >= 0 (default 0)")
    p.add_argument(
        "--sim-hz",
        dest="sim_hz",
        type=float,
        default=None,
        help="simulation frequency of highway-env's vehicle [Hz]: a multiple of 1/dt, at most "
        "100000 (default the env's, 1000)",
    )
    p.add_argument(
        "--env-kwargs",
        dest="env_kwargs",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="scenario fields over the preset, as for `lanekeep evaluate` (e.g. v_range:[40,40])",
    )
    p.add_argument(
        "--sweep",
        action="store_true",
        help="add the linearity sweep (driven by the first CONTROLLER's steering)",
    )
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument("--out", metavar="DIR", default=None, help="write the report into DIR (new)")


def run(args: argparse.Namespace) -> int:
    import torch

    from agents.config import parse_overrides
    from lanekeep_env.highway import DEFAULT_SIM_HZ
    from studies.crosscheck import crosscheck, crosscheck_markdown, linearity_sweep
    from studies.output import check_new_output_dir
    from studies.resolve import resolve_controller

    torch.set_num_threads(1)  # small MLP policies; the machine is shared
    if args.out is not None:
        check_new_output_dir(args.out)
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    sim_hz = DEFAULT_SIM_HZ if args.sim_hz is None else args.sim_hz
    overrides = parse_overrides(args.env_kwargs, "--env-kwargs")
    controllers = [resolve_controller(spec) for spec in args.controllers]
    res = crosscheck(
        controllers,
        args.scenario,
        args.episodes,
        args.seed,
        sim_hz=sim_hz,
        progress=args.progress,
        **overrides,
    )
    if args.sweep:
        res.sweep = linearity_sweep(controllers[0], sim_hz=sim_hz, progress=args.progress)
    print("\n".join(crosscheck_markdown(res)))
    if args.out is not None:
        from studies.crosscheck import write_crosscheck

        write_crosscheck(res, args.out)
        print(f"report: {args.out}/report.md")
    return 0
