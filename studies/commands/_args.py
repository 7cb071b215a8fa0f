"""Argument types shared by the subcommands."""

from __future__ import annotations

import argparse
from collections.abc import Callable

__all__ = ["float_list"]


def float_list(name: str) -> Callable[[str], list[float]]:
    """An argparse type for comma-separated numbers (``"10,20,40"``); ``name`` is the flag."""

    def parse(text: str) -> list[float]:
        try:
            return [float(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name}: expected comma-separated numbers, got {text!r}"
            ) from None

    return parse
