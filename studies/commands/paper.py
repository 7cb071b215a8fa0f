"""``lanekeep paper``: reproduce sections 2-3 of the paper (figures 4-11) and check its claims."""

from __future__ import annotations

import argparse
import sys

HELP = "reproduce the paper's figures 4-11 and check its quantitative claims"
DESCRIPTION = (
    "Write the paper's figures 4-11 (step responses, Bode diagrams of V_CG, W, V_S, the "
    "controller requirements of Fig. 8, pole/zero loci and damping) as PNG files, computed "
    "from lanekeep's plant model with python-control, and claims.json / claims.md: every "
    "quantitative statement of sections 2-4 the model can check, with the paper's value, "
    "the computed value, the criterion and whether they agree. Files are written atomically "
    "into --out (created if missing; files of the same names are replaced)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output directory (created if missing)")
    p.add_argument(
        "--dpi",
        type=int,
        default=110,
        help="PNG resolution, 20-600 (studies.paper_report.DPI_RANGE; default 110)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def run(args: argparse.Namespace) -> int:
    from studies.paper_report import check_out_dir, write_paper

    check_out_dir(args.out)
    res = write_paper(args.out, dpi=args.dpi, progress=None if args.quiet else sys.stderr)
    s = res.summary
    print(
        f"{len(res.files)} files in {res.out_dir}: {s['n_agree']} of {s['n_claims']} claims "
        f"agree; disagree: {', '.join(s['disagree']) or 'none'}"
    )
    return 0
