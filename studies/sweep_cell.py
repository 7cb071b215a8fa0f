"""One cell of a sweep: train (learned cells), evaluate and audit, into ``DIR/cells/<id>``.

A cell directory holds what the single commands write:

- ``run/``: the training run (``lanekeep train --out``), learned cells only;
- ``evaluation/``: ``lanekeep evaluate --out`` (``report.md``, ``evaluation.json``, plots);
- ``audit/``: ``lanekeep audit --out`` (``report.md``, ``audit.json``, ``loops.json``, plots);
- ``cell.json``: the cell, its wall times and the path of each part, written last: a cell
  is complete when it exists and each part is complete;
- ``progress.json`` while it runs (phase, steps done of total): how the sweep's progress
  display follows workers in other processes or on other machines of a Ray cluster.

Every part is written atomically (a temporary sibling renamed into place) and the state of a
cell is read from these files alone, so a sweep killed at any moment resumes where it stood:
complete parts are kept, an interrupted training continues from its newest checkpoint
(``lanekeep train --resume``), and a half-written report directory never exists.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from studies.sweep_spec import Cell, SweepSpec, parse_spec

__all__ = ["PROGRESS_FILE", "cell_dir", "cell_status", "read_progress", "run_cell"]

PROGRESS_FILE = "progress.json"


def cell_dir(sweep_dir: str | Path, cell: Cell) -> Path:
    """``DIR/cells/<cell id>``."""
    return Path(sweep_dir) / "cells" / cell.id


def _json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _train_done(run: Path, steps: int) -> bool:
    summary = _json(run / "summary.json")
    return summary is not None and int(summary.get("steps", -1)) >= steps


def cell_status(sweep_dir: str | Path, spec: SweepSpec, cell: Cell) -> str:
    """``"done"``, ``"partial"`` (something of it exists) or ``"new"``."""
    d = cell_dir(sweep_dir, cell)
    if not d.exists():
        return "new"
    parts = [
        (d / "evaluation" / "evaluation.json").is_file(),
        (d / "audit" / "audit.json").is_file(),
    ]
    if cell.kind == "learned":
        parts.append(_train_done(d / "run", spec.train_config(cell).steps))
    return "done" if all(parts) and (d / "cell.json").is_file() else "partial"


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


def _progress(d: Path, phase: str, done: int = 0, total: int = 0) -> None:
    _write_json(
        d / PROGRESS_FILE,
        {"phase": phase, "done": done, "total": total, "pid": os.getpid(), "time": time.time()},
    )


def read_progress(sweep_dir: str | Path, cell: Cell) -> dict[str, Any] | None:
    """The running cell's ``progress.json`` (None if absent or being replaced)."""
    return _json(cell_dir(sweep_dir, cell) / PROGRESS_FILE)


def _progress_callback(d: Path, total: int, every_s: float = 1.0):
    from stable_baselines3.common.callbacks import BaseCallback

    class ProgressFile(BaseCallback):
        """Writes the steps done to ``progress.json`` at most every ``every_s`` seconds."""

        def __init__(self) -> None:
            super().__init__()
            self._last = 0.0

        def _on_step(self) -> bool:
            now = time.monotonic()
            if now - self._last >= every_s:
                self._last = now
                _progress(d, "train", min(int(self.model.num_timesteps), total), total)
            return True

    return ProgressFile()


def _clean_partials(d: Path) -> None:
    """Remove temporaries a killed writer left (``.evaluation.*``, ``.audit.*``, ``.*.tmp``)."""
    for p in d.glob(".*"):
        if p.name.startswith((".evaluation.", ".audit.")) and p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        elif p.name.endswith(".tmp"):
            p.unlink(missing_ok=True)


def run_cell(spec_data: dict[str, Any], sweep_dir: str, cell_data: dict[str, Any]) -> dict:
    """Bring one cell to completion (plain-data arguments, so any process or Ray task can
    run it); returns the contents of its ``cell.json``.

    Raises
    ------
    KeyboardInterrupt
        Training was interrupted (SIGINT/SIGTERM); its checkpoint is written, and the next
        run of the sweep resumes it.
    """
    import torch

    from agents.train import train
    from studies.audit_report import write_audit
    from studies.evaluate import evaluate
    from studies.evaluate_report import write_report
    from studies.resolve import resolve_controller

    torch.set_num_threads(1)
    spec = parse_spec(spec_data)
    cell = Cell(**{k: v for k, v in cell_data.items() if k != "id"})
    d = cell_dir(sweep_dir, cell)
    d.mkdir(parents=True, exist_ok=True)
    _clean_partials(d)
    walls: dict[str, float] = {}
    if cell.kind == "learned":
        cfg = spec.train_config(cell)
        run = d / "run"
        if not _train_done(run, cfg.steps):
            t0 = time.perf_counter()
            _progress(d, "train", 0, cfg.steps)
            resume = (run / "config.yml").is_file()
            train(
                cfg,
                run,
                resume=resume,
                progress=False,
                args={"sweep": str(sweep_dir)},
                command=f"lanekeep sweep (cell {cell.id})",
                extra_callbacks=[_progress_callback(d, cfg.steps)],
            )
            walls["train_s"] = time.perf_counter() - t0
        controller = resolve_controller(str(run))
        controller.name = cell.id  # reports name the cell, not its absolute path
    else:
        controller = resolve_controller(cell.name)
    ev = spec.evaluation
    if not (d / "evaluation" / "evaluation.json").is_file():
        _progress(d, "evaluate")
        t0 = time.perf_counter()
        result = evaluate(
            [controller], ev["scenario"], ev["episodes"], ev["seed"], progress=False, **ev["env"]
        )
        write_report(result, [controller], d / "evaluation")
        walls["evaluate_s"] = time.perf_counter() - t0
    if not (d / "audit" / "audit.json").is_file():
        _progress(d, "audit")
        t0 = time.perf_counter()
        a = spec.audit
        write_audit(controller, (a["v"], a["mu"], a["actuator_hz"]), d / "audit")
        walls["audit_s"] = time.perf_counter() - t0
    info = {
        "cell": cell.to_dict(),
        "controller": controller.name,
        "run": "run" if cell.kind == "learned" else None,
        "evaluation": "evaluation/evaluation.json",
        "audit": "audit/audit.json",
        "wall_time_s": walls,
        "pid": os.getpid(),
    }
    _write_json(d / "cell.json", info)
    (d / PROGRESS_FILE).unlink(missing_ok=True)
    return info
