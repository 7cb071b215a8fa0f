"""Where a sweep's cells run: a local pool of worker processes, or Ray tasks.

Both backends run :func:`studies.sweep_cell.run_cell` on plain-data arguments and report
to the same :class:`SweepDisplay`, which reads each running cell's ``progress.json``; a
cell's results are its files, so the two backends give the same cells the same results.

Signals: on SIGINT or SIGTERM no new cell starts; the local backend forwards the signal to
its workers (a training writes its checkpoint and stops at the next rollout boundary), the
Ray backend cancels its tasks (Ray raises KeyboardInterrupt inside them, with the same
effect). The sweep then raises :class:`SweepInterrupted`; running it again resumes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from studies.sweep_cell import cell_dir, read_progress, run_cell
from studies.sweep_spec import Cell

__all__ = ["BACKENDS", "SweepDisplay", "SweepInterrupted", "ray_session", "run_local", "run_ray"]

BACKENDS = ("local", "ray")


class SweepInterrupted(KeyboardInterrupt):
    """The sweep stopped on a signal after its running cells wrote their checkpoints."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@dataclass
class Outcome:
    """What became of the cells that were run."""

    done: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # cell id -> error (one line)


class SweepDisplay:
    """One bar for the sweep (cells done / total, ETA) and one line per running cell.

    On a terminal it is a live ``rich`` display; otherwise (CI logs, files) one line per
    started and finished cell, with the sweep's count and ETA.
    """

    def __init__(self, sweep_dir: Path, total: int, done: int, *, enabled: bool = True) -> None:
        self.sweep_dir = sweep_dir
        self.total, self.done = total, done
        self._start_done = done
        self.enabled = enabled
        self.live = enabled and sys.stderr.isatty()
        self._t0 = time.monotonic()
        self._progress = None
        self._tasks: dict[str, Any] = {}

    def __enter__(self) -> SweepDisplay:
        if self.live:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[note]}"),
                console=Console(stderr=True),
                refresh_per_second=4,
            )
            self._progress.__enter__()
            self._sweep = self._progress.add_task(
                "sweep", total=self.total, completed=self.done, note="cells"
            )
        return self

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)

    def _eta(self) -> str:
        ran = self.done - self._start_done
        left = self.total - self.done
        if ran <= 0 or left <= 0:
            return "ETA -" if left else "ETA 0 s"
        return f"ETA {(time.monotonic() - self._t0) / ran * left:.0f} s"

    def _line(self, text: str) -> None:
        if self.enabled and not self.live:
            print(f"[sweep {self.done}/{self.total}] {text}", file=sys.stderr, flush=True)

    def started(self, cell: Cell) -> None:
        if self._progress is not None:
            self._tasks[cell.id] = self._progress.add_task(f"  {cell.id}", total=None, note="")
        self._line(f"start {cell.id}")

    def finished(self, cell: Cell, error: str | None = None) -> None:
        if error is None:
            self.done += 1
        if self._progress is not None:
            task = self._tasks.pop(cell.id, None)
            if task is not None:
                self._progress.remove_task(task)
            self._progress.update(self._sweep, completed=self.done)
            if error is not None:
                self._progress.console.print(f"[red]cell {cell.id} failed:[/red] {error}")
        self._line(
            f"{'FAILED ' if error else 'done '}{cell.id}"
            f"{': ' + error if error else ''}; {self._eta()}"
        )

    def poll(self, running: Sequence[Cell]) -> None:
        """Refresh the running cells' lines from their ``progress.json``."""
        if self._progress is None:
            return
        for cell in running:
            task = self._tasks.get(cell.id)
            p = read_progress(self.sweep_dir, cell)
            if task is None or p is None:
                continue
            if p.get("phase") == "train" and p.get("total"):
                self._progress.update(
                    task, total=p["total"], completed=p["done"], note="train steps"
                )
            else:
                self._progress.update(task, note=str(p.get("phase", "")))


@contextmanager
def _signals() -> Iterator[Callable[[], int | None]]:
    """Record SIGINT/SIGTERM instead of raising; yields a getter of the first signal."""
    got: list[int] = []

    def handler(signum, _frame):
        got.append(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: got[0] if got else None
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _error_line(sweep_dir: Path, cell: Cell) -> str:
    log = cell_dir(sweep_dir, cell) / "error.log"
    try:
        lines = [x for x in log.read_text().splitlines() if x.strip()]
    except OSError:
        return "the worker died (no error.log)"
    return f"{lines[-1] if lines else 'error'} (see {log})"


#: the environment of every worker: one thread per library. Each worker is one cell on one
#: CPU; OpenBLAS's own threads on the tiny matrices of the model otherwise spin on the other
#: core and halve the speed of two workers (measured: PPO cells took 12 s instead of 5 s).
WORKER_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}


@contextmanager
def _worker_environ() -> Iterator[None]:
    """Set :data:`WORKER_ENV` while worker processes are started (they inherit it)."""
    old = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# --------------------------------------------------------------------------- local
def _logged_run(spec_data: dict, sweep_dir: str, cell_data: dict) -> dict:
    """:func:`run_cell`, keeping the traceback of a failure in the cell's ``error.log``
    (and removing an old one on success); both backends run cells through it."""
    d = Path(sweep_dir) / "cells" / cell_data["id"]
    try:
        info = run_cell(spec_data, sweep_dir, cell_data)
    except KeyboardInterrupt:
        raise
    except Exception:
        d.mkdir(parents=True, exist_ok=True)
        (d / "error.log").write_text(traceback.format_exc())
        raise
    (d / "error.log").unlink(missing_ok=True)
    return info


def _run_one(spec_data: dict, sweep_dir: str, cell_data: dict) -> int:
    """Run one cell in this worker: 0 done, 1 error (traceback in ``error.log``), 128 +
    signal when interrupted."""
    try:
        _logged_run(spec_data, sweep_dir, cell_data)
    except KeyboardInterrupt as exc:
        return 128 + int(getattr(exc, "signum", signal.SIGINT))
    except Exception:
        return 1
    return 0


def _worker(index: int, spec_data: dict, sweep_dir: str, tasks, results, stop) -> None:
    """A long-lived worker process: takes cells from ``tasks`` until None, a stop or a
    signal. Kept alive between cells, so torch, SB3 and the compiled env load once."""
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # SIGTERM like Ctrl-C
    try:
        while not stop.is_set():
            cell_data = tasks.get()
            if cell_data is None or stop.is_set():
                return
            results.put(("start", index, cell_data["id"], None))
            status = _run_one(spec_data, sweep_dir, cell_data)
            results.put(("end", index, cell_data["id"], status))
            if status > 128:
                return
    except KeyboardInterrupt:  # a signal while idle
        return


def run_local(
    spec_data: dict, sweep_dir: Path, cells: Sequence[Cell], workers: int, display: SweepDisplay
) -> Outcome:
    """Run ``cells`` on ``workers`` spawned worker processes (each single-threaded, each
    running one cell after another)."""
    import queue as queue_mod

    ctx = mp.get_context("spawn")
    by_id = {c.id: c for c in cells}
    tasks, results, stop = ctx.Queue(), ctx.Queue(), ctx.Event()
    for cell in cells:
        tasks.put(cell.to_dict())
    n = min(workers, len(cells))
    for _ in range(n):
        tasks.put(None)
    procs = [
        ctx.Process(
            target=_worker,
            args=(i, spec_data, str(sweep_dir), tasks, results, stop),
            name=f"lanekeep-sweep-worker-{i}",
        )
        for i in range(n)
    ]
    running: dict[int, Cell] = {}  # worker index -> its cell
    pending = set(by_id)
    outcome = Outcome()
    with _signals() as stopped:
        with _worker_environ():
            for p in procs:
                p.start()
        forwarded = False
        while pending and (any(p.is_alive() for p in procs) or not results.empty()):
            sig = stopped()
            if sig is not None and not forwarded:
                stop.set()
                for p in procs:
                    if p.is_alive():
                        os.kill(p.pid, sig)
                forwarded = True
            try:
                kind, i, cid, status = results.get(timeout=0.2)
            except queue_mod.Empty:
                for i, p in enumerate(procs):  # a worker that died mid-cell (a crash)
                    if not p.is_alive() and i in running and results.empty():
                        cell = running.pop(i)
                        pending.discard(cell.id)
                        if not forwarded:
                            err = _error_line(sweep_dir, cell)
                            outcome.failed[cell.id] = err
                            display.finished(cell, err)
                display.poll(list(running.values()))
                continue
            cell = by_id[cid]
            if kind == "start":
                running[i] = cell
                display.started(cell)
                continue
            running.pop(i, None)
            pending.discard(cid)
            if status == 0:
                outcome.done.append(cid)
                display.finished(cell)
            elif status > 128:
                display.finished(cell, f"interrupted ({signal.Signals(status - 128).name})")
            else:
                err = _error_line(sweep_dir, cell)
                outcome.failed[cid] = err
                display.finished(cell, err)
        stop.set()
        for p in procs:
            p.join(timeout=60)
        sig = stopped()
    if sig is not None:
        raise SweepInterrupted(sig)
    return outcome


# --------------------------------------------------------------------------- ray
@contextmanager
def ray_session(workers: int, address: str | None = None) -> Iterator[None]:
    """Ray for a sweep: connected to the cluster at ``address``, else a new local Ray
    instance with ``workers`` CPUs; shut down at the end if this call started it. Entered
    (after the lock) before the sweep directory is made, so that a cluster that cannot be
    reached leaves nothing behind (a ``ValueError`` naming ``--address``)."""
    try:
        import ray
    except ImportError:
        raise ValueError(
            "--backend ray: Ray is not installed (pip install 'lanekeep[ray]')"
        ) from None

    started_here = not ray.is_initialized()
    if started_here:
        kw: dict[str, Any] = {
            "include_dashboard": False,
            "logging_level": "ERROR",
            "log_to_driver": True,
            "runtime_env": {"env_vars": dict(WORKER_ENV)},
        }
        if address is None:
            kw["num_cpus"] = workers
        try:
            ray.init(address=address, **kw)
        except (ConnectionError, TimeoutError, RuntimeError, ValueError) as exc:
            what = (
                f"--address {address}: cannot connect to the Ray cluster"
                if address
                else ("--backend ray: cannot start a local Ray instance")
            )
            detail = str(exc).strip().splitlines()
            raise ValueError(
                f"{what} ({type(exc).__name__}{': ' + detail[0] if detail else ''})"
            ) from None
    try:
        yield
    finally:
        if started_here:
            ray.shutdown()


def run_ray(
    spec_data: dict, sweep_dir: Path, cells: Sequence[Cell], display: SweepDisplay
) -> Outcome:
    """Run ``cells`` as Ray tasks (1 CPU each), inside :func:`ray_session`. Run directories
    are written to ``sweep_dir``, which every node must see at the same path (a shared
    filesystem)."""
    import ray

    task = ray.remote(num_cpus=1, max_retries=0)(_logged_run)
    outcome = Outcome()
    refs = {}
    with _signals() as stopped:
        for cell in cells:
            refs[task.remote(spec_data, str(sweep_dir), cell.to_dict())] = cell
        shown: set[Cell] = set()
        cancelled = False
        while refs:
            sig = stopped()
            if sig is not None and not cancelled:
                for ref in refs:
                    ray.cancel(ref, force=False)  # KeyboardInterrupt inside the task
                cancelled = True
            for cell in refs.values():  # a Ray task has started once it wrote progress
                if cell not in shown and read_progress(sweep_dir, cell) is not None:
                    shown.add(cell)
                    display.started(cell)
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
            for ref in ready:
                cell = refs.pop(ref)
                if cell not in shown:
                    display.started(cell)
                try:
                    ray.get(ref)
                except (ray.exceptions.TaskCancelledError, KeyboardInterrupt):
                    display.finished(cell, "interrupted")
                except ray.exceptions.RayError as exc:
                    if cancelled:
                        display.finished(cell, "interrupted")
                    else:
                        err = (
                            _error_line(sweep_dir, cell)
                            if (cell_dir(sweep_dir, cell) / "error.log").is_file()
                            else str(exc).splitlines()[0]
                        )
                        outcome.failed[cell.id] = err
                        display.finished(cell, err)
                else:
                    outcome.done.append(cell.id)
                    display.finished(cell)
            display.poll([c for c in refs.values() if c in shown])
        sig = stopped()
    if sig is not None:
        raise SweepInterrupted(sig)
    return outcome
