"""``lanekeep margins``: stability margins measured on the real closed loop in the env."""

from __future__ import annotations

import argparse
import json

from studies.commands._args import float_list

HELP = "measure gain and delay margins on the real closed loop in the env, vs the linear audit"
DESCRIPTION = (
    "Insert a gain k or a pure delay at the steering command of each CONTROLLER (registered "
    "name or learned-policy run directory) running in the env (noise off, fixed v, mu and "
    "actuator, steering limits off unless --limits), excite it with a curvature pulse of "
    "EXCITATION x 0.2 g / v^2 and find, by batched bisection, the largest k > 1, the "
    "smallest k < 1 and the largest delay for which the response still decays. Prints the "
    "measured margins next to the linear audit's (the sampled loop), their ratio and a "
    "verdict per point. Definitions: studies/measured_margins.py."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "controllers",
        metavar="CONTROLLER",
        nargs="+",
        help="registered controller name (see `lanekeep controllers`) or a run directory",
    )
    p.add_argument(
        "--v",
        type=float_list,
        default=[40.0],
        help="speeds [m/s], comma-separated, each in 1-150 (default 40)",
    )
    p.add_argument(
        "--mu",
        type=float_list,
        default=[0.5, 1.0],
        help="adhesion values in [0.05, 1], comma-sep. (default 0.5,1)",
    )
    p.add_argument(
        "--actuator-hz",
        dest="actuator_hz",
        type=float_list,
        default=[5.0, 10.0],
        help="actuator -3 dB bandwidths [Hz], comma-separated, each in 1-50 (default 5,10)",
    )
    p.add_argument(
        "--excitation",
        type=float_list,
        default=[0.01, 1.0],
        help="curvature pulse amplitudes as fractions of the nominal step 0.2 g / v^2, "
        "each in (0, 2 v^2] (the env's curvature range; default 0.01,1)",
    )
    p.add_argument(
        "--limits",
        action="store_true",
        help="keep the env's steering-angle and steering-rate limits",
    )
    p.add_argument(
        "--env-kwargs",
        dest="env_kwargs",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="scenario fields of the test env, as for `lanekeep train` (e.g. d_lane:1.5); "
        "speed, adhesion, actuator, noise and the road are set by the measurement",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object {points: [...]}")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="write margins.json, margins.md and a figure into DIR (new)",
    )


def _fmt(x, unit: str = "") -> str:
    return "none" if x is None else f"{x:.4g}{unit}"


def _gm(x) -> str:
    """A gain margin factor with its dB value (the audit's gain_margin_db)."""
    import math

    return "none" if x is None else f"{x:.4g} ({20 * math.log10(x):+.2f} dB)"


def table(points) -> str:
    """The side-by-side table (Markdown) of measured and linear margins."""
    head = (
        "| controller | v | mu | act [Hz] | exc | GM up meas / lin | GM down meas / lin "
        "| delay meas / lin [s] | ratios (up, down, delay) | verdict |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for p in points:
        m, lin, r = p.measured, p.linear, p.ratio
        ratios = ", ".join(
            _fmt(r[k]) for k in ("gain_margin_up", "gain_margin_down", "delay_margin_s")
        )
        stab = "" if p.stable_measured else " (unstable at k = 1)"
        rows.append(
            f"| {p.controller} | {p.v:g} | {p.mu:g} | {p.actuator_hz:g} | {p.excitation:g} "
            f"| {_gm(m.gain_margin_up)} / {_gm(lin.gain_margin_up)} "
            f"| {_gm(m.gain_margin_down)} / {_gm(lin.gain_margin_down)} "
            f"| {_fmt(m.delay_margin_s)} / {_fmt(lin.delay_margin_s)} | {ratios} "
            f"| {p.verdict}{stab} |"
        )
    return head + "\n".join(rows) + "\n"


def run(args: argparse.Namespace) -> int:
    from agents.config import parse_overrides
    from lanekeep_env.scenarios import get_scenario
    from studies.learned import is_learned
    from studies.measured_margins import MarginSettings, measure_margins
    from studies.output import check_new_output_dir
    from studies.resolve import resolve_controller

    out = check_new_output_dir(args.out) if args.out is not None else None
    overrides = parse_overrides(args.env_kwargs, "--env-kwargs")
    base = get_scenario("nominal", **overrides) if overrides else None
    controllers = [resolve_controller(spec) for spec in args.controllers]
    if any(is_learned(c) for c in controllers):
        import torch

        torch.set_num_threads(1)  # small MLPs, batch of ~100: one thread is fastest
    points = measure_margins(
        controllers,
        args.v,
        args.mu,
        args.actuator_hz,
        args.excitation,
        settings=MarginSettings(limits=args.limits),
        base=base,
        progress=args.progress,
    )
    if out is not None:
        from studies.margins_report import write_margins

        write_margins(points, out)
    if args.json:
        print(json.dumps({"points": [p.to_json() for p in points]}))
    else:
        print(table(points), end="")
        if out is not None:
            print(f"report: {out}/margins.md")
    return 0
