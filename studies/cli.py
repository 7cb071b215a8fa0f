"""The ``lanekeep`` command line: one thin argparse layer per subcommand.

Each subcommand lives in :mod:`studies.commands` as a module with ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``; it calls one library function. Modules
are imported only when their subcommand runs, so ``lanekeep plant`` does not load torch.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path

# One BLAS/OpenMP thread unless the caller sets otherwise (before numpy loads): lanekeep's
# matrices are tiny, and OpenBLAS's threads spin on the other core (two sweep workers ran
# their PPO cells in 12 s instead of 5 s; one `lanekeep train` of the small preset 10 -> 8 s).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

#: subcommand name -> module in studies.commands
COMMANDS: dict[str, str] = {
    "plant": "plant",
    "paper": "paper",
    "audit": "audit",
    "controllers": "controllers",
    "train": "train",
    "report": "report",
    "linearize": "linearize",
    "evaluate": "evaluate",
    "margins": "margins",
    "crosscheck": "crosscheck",
    "sweep": "sweep",
    "design": "design",
    "frontier": "frontier",
}


class CLIError(Exception):
    """A user error: printed as one line ``lanekeep <cmd>: error: ...``, exit code 2."""


def _load(name: str):
    return importlib.import_module(f"studies.commands.{COMMANDS[name]}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lanekeep",
        description=(
            "Automatic highway steering: the paper's linear car model, a Gymnasium env, "
            "classical and learned steering controllers, and one linear audit for all."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        mod = _load(name)
        p = sub.add_parser(name, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        mod.add_arguments(p)
        p.set_defaults(_module=mod)
    return parser


def _path_error(args: argparse.Namespace, exc: OSError) -> str:
    """One line for an OS error on a path, naming the path the user gave (``--out`` when
    the failing path lies inside it or is a temporary sibling of it) and the reason."""
    failing = exc.filename
    out = getattr(args, "out", None)
    if out is not None and str(out).strip() and failing is not None:
        user = Path(out).absolute()
        f = Path(str(failing)).absolute()
        if (
            f == user
            or user in f.parents
            or (f.parent == user.parent and f.name.startswith(f".{user.name}"))
        ):
            failing = out  # not the internal temporary name
    reason = exc.strerror or str(exc) or type(exc).__name__
    return f"cannot write {failing}: {reason}" if failing is not None else reason


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except FileNotFoundError as exc:
        msg = _path_error(args, exc) if exc.errno is not None else str(exc)  # OS or ours
        print(f"lanekeep {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except (CLIError, ValueError) as exc:
        print(f"lanekeep {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `lanekeep linearize RUN --json | head`
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout
        print(f"lanekeep {args.command}: error: the output pipe was closed early", file=sys.stderr)
        return 2
    except OSError as exc:  # permissions, a file where a directory should be, a full disk
        print(f"lanekeep {args.command}: error: {_path_error(args, exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
