"""``lanekeep audit``: the loop audit of one controller over a grid of operating points."""

from __future__ import annotations

import argparse
import json

from studies.commands._args import float_list

HELP = "audit a controller's loop over v x mu x actuator (margins, damping, bound 17, ...)"
DESCRIPTION = (
    "Close the controller's LTI form around the car at every grid point and check the "
    "paper's requirements: stability, gain/phase/delay/disk margins (loop broken at the "
    "steering command), least closed-loop damping vs the car's D_p, ||H||inf vs bound (17), "
    "bandwidth ddot y_ref -> ddot y_S and its gain above 5 Hz, the damping of every pole, "
    "the worst phase margin over all crossovers (35 deg, and the paper's 50 deg), the "
    "roll-off of every input, peak |dy_S|, steering angle and rate for the nominal curvature "
    "step, and the RMS steering rate that the env's sensor noise causes. Verdicts come in "
    "two sets, 'project' and 'paper'. Prints a summary, or one JSON object with --json; --out DIR "
    "writes a Markdown report with figures, audit.json and loops.json: the SISO loop L of "
    "every grid point (broken at the steering command, sampled as it runs; A, B, C, D, dt "
    "for control.ss and its w-plane form for control.stability_margins), points[i] "
    "matching audit.json's points[i]. Definitions: studies/audit.py, studies/loop_export.py."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "controller",
        metavar="CONTROLLER",
        help="registered controller name (see `lanekeep controllers`) or a run directory",
    )
    p.add_argument(
        "--v",
        type=float_list,
        default=None,
        help="speeds [m/s], comma-separated, each in 1-150 (default 10,15,...,40)",
    )
    p.add_argument(
        "--mu",
        type=float_list,
        default=None,
        help="road adhesion values in [0.05, 1], comma-separated (default 0.5,0.6,...,1.0)",
    )
    p.add_argument(
        "--actuator-hz",
        dest="actuator_hz",
        type=float_list,
        default=None,
        help="actuator -3 dB bandwidths [Hz], comma-separated, each in 1-50 (default 5,10)",
    )
    p.add_argument(
        "--d-s",
        dest="d_s",
        type=float,
        default=None,
        help="override the sensor look-ahead d_S [m] (default: what the controller declares, "
        "else 1.96)",
    )
    p.add_argument(
        "--d-t",
        dest="d_t",
        type=float,
        default=None,
        help="override the tail sensor distance d_T [m] (default: controller's, else 2.84)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="write report.md, figures, audit.json and loops.json (the loop L of every grid "
        "point as state-space matrices, for python-control) into this new directory",
    )


def run(args: argparse.Namespace) -> int:
    from studies.audit import DEFAULT_ACTUATOR_HZ, DEFAULT_MU, DEFAULT_V, check_grid
    from studies.audit_report import write_audit
    from studies.resolve import controller_geometry, resolve_controller

    grid = check_grid(
        DEFAULT_V if args.v is None else args.v,
        DEFAULT_MU if args.mu is None else args.mu,
        DEFAULT_ACTUATOR_HZ if args.actuator_hz is None else args.actuator_hz,
    )
    controller = resolve_controller(args.controller)
    geometry = controller_geometry(controller, d_s=args.d_s, d_t=args.d_t)
    result, learned = write_audit(controller, grid, args.out, geometry=geometry)
    if args.json:
        out = result.to_json()
        if learned is not None:
            out["trim"] = learned["trim"]
            out["validity"] = {**learned["validity"], "verdict": learned["verdict"]}
        print(json.dumps(out))
    else:
        from studies.audit_report import summary_text

        print(summary_text(result))
        if learned is not None:
            print(f"linearization at v = {learned['v']:g} m/s: {learned['verdict']}")
        if args.out:
            print(f"report: {args.out}/report.md")
            print(f"loops:  {args.out}/loops.json")
    return 0
