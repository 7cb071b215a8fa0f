"""Resolve a controller specification (a registry name or a run directory) to a
:class:`~lanekeep_env.controller.Controller`, and read the sensor geometry it needs.

This is the one place where ``lanekeep audit CONTROLLER`` (and any other study) turns
``CONTROLLER`` into an object, for classical designs and learned policies alike.
"""

from __future__ import annotations

import math
import os

from lanekeep_env.controller import Controller
from lanekeep_env.params import SensorGeometry

__all__ = ["GEOMETRY_ATTRIBUTES", "controller_geometry", "resolve_controller"]

#: Attributes read (in this order) by :func:`controller_geometry`.
GEOMETRY_ATTRIBUTES = ("geometry", "required_geometry", "sensor_geometry")


def resolve_controller(spec: str) -> Controller:
    """The controller named by ``spec``.

    Parameters
    ----------
    spec : str
        A name in the classical registry (``classical.registry.list_controllers()``), a
        training run directory (containing ``config.yml``): its learned policy,
        :class:`agents.policy.LearnedController`, or an LTI file (``*.json``,
        :mod:`classical.lti_file`, e.g. a direct design).

    Raises
    ------
    ValueError
        If ``spec`` is empty, a directory without ``config.yml``, or an unknown name (the
        message lists the known names); errors of loading a run directory propagate
        (``FileNotFoundError`` for missing model files, ``ValueError`` for corrupt ones).
    """
    spec = str(spec).strip()
    if not spec:
        raise ValueError("CONTROLLER must be a registered controller name, got ''")
    if os.path.isdir(spec):
        if not os.path.isfile(os.path.join(spec, "config.yml")):
            raise ValueError(
                f"CONTROLLER {spec!r} is a directory without config.yml: not a training run "
                "directory; give a registered controller name or a run directory"
            )
        from agents.policy import LearnedController

        return LearnedController(spec)
    from classical.lti_file import is_lti_file, load_lti_controller
    from classical.registry import get_controller, list_controllers

    if is_lti_file(spec):
        return load_lti_controller(spec)

    if spec not in list_controllers() and (os.sep in spec or os.path.exists(spec)):
        what = "not a run directory" if os.path.exists(spec) else "no such run directory"
        raise ValueError(
            f"CONTROLLER {spec!r}: {what} (and not a registered controller name; see "
            "`lanekeep controllers`)"
        )
    return get_controller(spec)


def _as_geometry(value: object, base: SensorGeometry) -> SensorGeometry | None:
    if value is None:
        return None
    if callable(value) and not isinstance(value, SensorGeometry):
        value = value()
    if isinstance(value, SensorGeometry):
        return value
    if isinstance(value, int | float) and math.isfinite(float(value)):
        return SensorGeometry(d_s=float(value), d_t=base.d_t)
    raise ValueError(
        f"controller geometry must be a SensorGeometry or a look-ahead d_s [m], got {value!r}"
    )


def controller_geometry(
    controller: Controller,
    *,
    d_s: float | None = None,
    d_t: float | None = None,
) -> SensorGeometry:
    """The sensor geometry to analyse ``controller`` with.

    Read, in this order: the first of the attributes :data:`GEOMETRY_ATTRIBUTES` that is
    present and not None (a :class:`SensorGeometry`, a look-ahead d_S [m], or a callable
    returning either); else the attributes ``d_s`` / ``d_t`` [m]; else the default
    :class:`SensorGeometry` (d_S = 1.96 m, d_T = 2.84 m). Explicit ``d_s`` / ``d_t``
    arguments (the CLI's ``--d-s`` / ``--d-t``) override what the controller says.
    """
    base = SensorGeometry()
    geom: SensorGeometry | None = None
    for attr in GEOMETRY_ATTRIBUTES:
        geom = _as_geometry(getattr(controller, attr, None), base)
        if geom is not None:
            break
    if geom is None:
        c_ds, c_dt = getattr(controller, "d_s", None), getattr(controller, "d_t", None)
        geom = SensorGeometry(
            d_s=base.d_s if c_ds is None else float(c_ds),
            d_t=base.d_t if c_dt is None else float(c_dt),
        )
    return SensorGeometry(
        d_s=geom.d_s if d_s is None else d_s,
        d_t=geom.d_t if d_t is None else d_t,
    )
