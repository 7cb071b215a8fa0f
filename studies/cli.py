"""The ``lanekeep`` command line: one thin argparse layer per subcommand.

Each subcommand lives in :mod:`studies.commands` as a module with ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``; it calls one library function. Modules
are imported only when their subcommand runs, so ``lanekeep plant`` does not load torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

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


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except (CLIError, ValueError, FileNotFoundError) as exc:
        print(f"lanekeep {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
