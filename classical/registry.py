"""Registry of named controllers (``lanekeep controllers``).

Each entry is a factory ``() -> Controller``; :func:`get_controller` builds one by name.
Designs register themselves here from their own modules (see ``_FACTORIES``).
"""

from __future__ import annotations

from collections.abc import Callable

from lanekeep_env.controller import Controller

__all__ = ["get_controller", "list_controllers", "register"]

_FACTORIES: dict[str, Callable[[], Controller]] = {}


def register(name: str, factory: Callable[[], Controller]) -> None:
    """Add a controller factory under ``name`` (names are unique)."""
    if name in _FACTORIES:
        raise ValueError(f"controller name {name!r} is already registered")
    _FACTORIES[name] = factory


def _load_designs() -> None:
    """Import the design modules so that they register (idempotent)."""
    # Each design module calls register(...) at import; list them here.
    import classical.designs  # noqa: F401


def list_controllers() -> dict[str, str]:
    """Registered names with a one-line description each."""
    _load_designs()
    return {name: f().describe() for name, f in sorted(_FACTORIES.items())}


def get_controller(name: str) -> Controller:
    """Build the controller registered as ``name``; a ``ValueError`` lists the known names."""
    _load_designs()
    if name not in _FACTORIES:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(sorted(_FACTORIES))}")
    return _FACTORIES[name]()
