"""Registry of named controllers (``lanekeep controllers``).

The registry reads the designs' table, :data:`classical.designs.DESIGNS` (name -> factory,
description), and keeps no state of its own: there is nothing to register, and reloading
either module (``importlib.reload``) is harmless. A new design is one row of that table.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

from lanekeep_env.controller import Controller

if TYPE_CHECKING:
    from .designs import Design

__all__ = ["get_controller", "list_controllers"]


def _table() -> Mapping[str, Design]:
    """The designs' table as it is now (looked up on every call, so a reload is seen)."""
    from . import designs  # on first use, so that importing the registry stays cheap

    return designs.DESIGNS


def list_controllers() -> dict[str, str]:
    """The controller names, sorted, each with its one-line description."""
    return {name: row.description for name, row in sorted(_table().items())}


def get_controller(name: str) -> Controller:
    """Build the controller named ``name``.

    Raises
    ------
    ValueError
        If ``name`` is not in the table; the message lists the known names.
    """
    table = _table()
    if name not in table:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(sorted(table))}")
    return table[name].factory()
