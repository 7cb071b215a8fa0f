"""``lanekeep sweep``: algorithms x presets x seeds, locally or on Ray, with statistics."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "train/evaluate/audit algos x presets x seeds (local pool or Ray) and report statistics"
DESCRIPTION = (
    "Run every cell of the YAML spec (one `lanekeep train` run per algorithm x preset x "
    "scenario x seed, then its evaluation and audit, plus the classical designs' evaluation "
    "and audit) into DIR/cells, and write DIR/report (report.html, report.md, report.json): "
    "interquartile means with 95 % stratified-bootstrap CIs over the seeds (rliable), "
    "performance profiles and probabilities of improvement over the classical designs. "
    "Running it again resumes: complete cells are skipped, interrupted trainings continue "
    "from their checkpoints. Spec keys: studies/sweep_spec.py."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", metavar="SPEC.yml", type=Path, help="the sweep spec (YAML)")
    p.add_argument("--out", type=Path, required=True, help="sweep directory (new, or resumed)")
    p.add_argument(
        "--backend",
        default="local",
        choices=["local", "ray"],
        help="local: a pool of worker processes (default); ray: Ray tasks",
    )
    p.add_argument("--workers", type=int, default=1, help="cells at once, >= 1 (default 1)")
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join (e.g. auto or HOST:6379); default: start a local instance",
    )
    p.add_argument(
        "--bootstrap-reps",
        dest="reps",
        type=int,
        default=2000,
        help="bootstrap resamples of the confidence intervals, >= 100 (default 2000)",
    )
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress")


def run(args: argparse.Namespace) -> int:
    import sys

    from studies.sweep import run_sweep
    from studies.sweep_backends import SweepInterrupted

    if args.reps < 100:
        raise ValueError(f"--bootstrap-reps must be >= 100, got {args.reps}")
    try:
        res = run_sweep(
            args.spec,
            args.out,
            backend=args.backend,
            workers=args.workers,
            address=args.address,
            progress=args.progress,
            reps=args.reps,
        )
    except SweepInterrupted as exc:
        print(
            f"lanekeep sweep: interrupted ({exc}); run the same command again to resume",
            file=sys.stderr,
        )
        return 128 + exc.signum
    if res.outcome.failed:
        for cid, err in res.outcome.failed.items():
            print(f"lanekeep sweep: cell {cid} failed: {err}", file=sys.stderr)
        print(
            f"lanekeep sweep: {len(res.outcome.failed)} cell(s) failed; no report written. "
            "Run the same command again to retry them.",
            file=sys.stderr,
        )
        return 1
    print(
        f"sweep: {len(res.outcome.done)} cells run, {len(res.skipped)} already complete; "
        f"report: {res.report / 'report.html'}"
    )
    return 0
