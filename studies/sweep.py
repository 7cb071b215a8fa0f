"""``lanekeep sweep``: train, evaluate and audit every cell of a spec, then report statistics.

The sweep directory ``DIR``:

- ``spec.yml``: the validated spec (a rerun must give the same spec: it resumes);
- ``versions.json``: the versions and hardware of the process that started the sweep (each
  cell's run directory records its own, on the machine that trained it);
- ``cells/<id>/``: one cell each (:mod:`studies.sweep_cell`);
- ``report/``: the statistics report (:mod:`studies.sweep_report`), written when every
  cell is complete.

The sweep's state is recomputed from ``cells/`` at every start: complete cells are skipped,
interrupted ones resume. One process at a time may write ``DIR`` (an advisory lock,
:mod:`agents.run_lock`).
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from studies.sweep_backends import (
    BACKENDS,
    Outcome,
    SweepDisplay,
    ray_session,
    run_local,
    run_ray,
)
from studies.sweep_cell import cell_status
from studies.sweep_spec import SweepSpec, load_spec, parse_spec

__all__ = ["SweepResult", "run_sweep"]


@dataclass
class SweepResult:
    """What a sweep did: the cells run now, those complete before, failures, the report."""

    out: Path
    spec: SweepSpec
    skipped: list[str]
    outcome: Outcome
    report: Path | None


def _prepare(out: Path, spec: SweepSpec) -> None:
    """Create ``DIR`` with ``spec.yml``, or check that it holds a sweep of this spec."""
    from agents.provenance import versions

    saved = out / "spec.yml"
    if saved.is_file():
        try:
            old = parse_spec(yaml.safe_load(saved.read_text()))
        except (ValueError, yaml.YAMLError) as exc:
            raise ValueError(f"--out {out}: its spec.yml is corrupt ({exc})") from None
        if old.to_dict() != spec.to_dict():
            raise ValueError(
                f"--out {out} holds a sweep of another spec ({saved}); resume it with that "
                "spec, or choose a new --out"
            )
        return
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"--out {out}: exists and holds no sweep (no spec.yml)")
    out.mkdir(parents=True, exist_ok=True)
    (out / "versions.json").write_text(json.dumps(versions(), indent=2) + "\n")
    tmp = out / ".spec.yml.tmp"
    tmp.write_text(yaml.safe_dump(spec.to_dict(), sort_keys=False))
    tmp.replace(saved)


def run_sweep(
    spec_path: str | Path,
    out: str | Path,
    *,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    progress: bool = True,
    reps: int = 2000,
) -> SweepResult:
    """Run (or resume) the sweep of ``spec_path`` in ``out``; write the report when done.

    Parameters
    ----------
    backend : str
        ``local`` (a pool of ``workers`` processes) or ``ray`` (Ray tasks; ``address``
        joins a running cluster, else a local instance with ``workers`` CPUs starts).
    workers : int
        Cells run at once, >= 1 (each training single-threaded).
    reps : int
        Bootstrap resamples of the statistics.

    Raises
    ------
    ValueError
        A bad spec or argument (before anything runs), another spec in ``out``, or
        another process writing ``out``.
    studies.sweep_backends.SweepInterrupted
        On SIGINT/SIGTERM, after the running cells wrote their checkpoints.
    """
    from agents.run_lock import locked
    from studies.sweep_report import write_sweep_report

    if backend not in BACKENDS:
        raise ValueError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
    if address is not None and backend != "ray":
        raise ValueError("--address needs --backend ray")
    cpus = os.cpu_count() or 1
    if workers > cpus and address is None:
        raise ValueError(f"--workers {workers}: this machine has {cpus} CPUs")
    from studies.output import check_writable

    spec = load_spec(spec_path)
    out = check_writable(out).absolute()
    session = ray_session(workers, address) if backend == "ray" else contextlib.nullcontext()
    with locked(out, "--out"), session:  # Ray before DIR: an unreachable cluster leaves none
        _prepare(out, spec)
        cells = spec.cells()
        skipped = [c.id for c in cells if cell_status(out, spec, c) == "done"]
        todo = [c for c in cells if c.id not in skipped]
        if progress:
            import sys

            print(
                f"sweep {out}: {len(cells)} cells, {len(skipped)} complete, {len(todo)} to run "
                f"({backend}, {workers} worker{'s' if workers > 1 else ''})",
                file=sys.stderr,
            )
        with SweepDisplay(out, len(cells), len(skipped), enabled=progress) as display:
            if backend == "local":
                outcome = run_local(spec.to_dict(), out, todo, workers, display)
            else:
                outcome = run_ray(spec.to_dict(), out, todo, display)
        report = None
        if not outcome.failed:
            report = write_sweep_report(out, spec, reps=reps)
    return SweepResult(out, spec, skipped, outcome, report)
