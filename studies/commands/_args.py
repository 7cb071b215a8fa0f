"""Argument types shared by the subcommands."""

from __future__ import annotations

import argparse

__all__ = ["float_list"]


def float_list(text: str) -> list[float]:
    """An argparse type for comma-separated numbers (``"10,20,40"``); argparse names the flag."""
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None
