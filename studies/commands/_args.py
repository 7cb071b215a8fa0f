"""Argument types shared by the subcommands."""

from __future__ import annotations

import argparse

__all__ = ["float_list"]


def float_list(text: str) -> list[float]:
    """An argparse type for comma-separated numbers (``"10,20,40"``); argparse names the flag."""
    if not text.strip():
        return []  # an empty list: the command's own check names the flag
    items = text.split(",")
    if any(not x.strip() for x in items):  # "10,,40" or a trailing comma: not silently dropped
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got an empty item in {text!r}"
        )
    try:
        return [float(x) for x in items]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None
