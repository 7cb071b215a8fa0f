"""``lanekeep train``: train an SB3 steering policy on LaneKeep-v0 and write a run directory.

The run directory's layout, config, versions and envs are :mod:`agents.run_dir`'s. The
training envs are ``TrainConfig.n_envs`` envs of the backend ``TrainConfig.vec_env``
(default the compiled batch), with VecNormalize on top.

The deployed policy is: VecNormalize (obs_rms, clip_obs) -> deterministic actor -> action in
[-1, 1] (SB3 clips/unscales to the Box) -> the env scales it to delta.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .config import TrainConfig, algo_class, sb3_hyperparams
from .provenance import record_resume, versions
from .run_dir import (
    checkpoint_file,
    checkpoint_steps,
    eval_env_factory,
    eval_vec_env_factory,
    latest_checkpoint,
    load_run_config,
    make_env,
    make_training_env,
)
from .run_lock import locked

__all__ = ["TrainResult", "train"]

_OFF_POLICY = {"sac", "td3"}


def _prune_checkpoints(run_dir: Path, keep: int) -> None:
    """Delete every checkpoint but the newest ``keep`` (all its files; the model file, the
    mark of a complete checkpoint, first)."""
    for n in checkpoint_steps(run_dir)[:-keep]:
        for kind in ("model", "vecnormalize", "replay_buffer", "state"):
            checkpoint_file(run_dir, kind, n).unlink(missing_ok=True)


def _save_checkpoint(model, run_dir: Path, wall_time_s: float, keep: int | None = None) -> Path:
    """Model, VecNormalize, (off-policy) replay buffer and wall time at the current step count.

    Every file is written under a temporary name and renamed; the model file is renamed last,
    so its presence marks a complete checkpoint.
    """
    n = int(model.num_timesteps)
    final = checkpoint_file(run_dir, "model", n)
    final.parent.mkdir(exist_ok=True)

    def tmp(path: Path) -> Path:
        return path.with_name("." + path.name)

    model.save(tmp(final))
    vn = model.get_vec_normalize_env()
    if vn is not None:
        path = checkpoint_file(run_dir, "vecnormalize", n)
        vn.save(str(tmp(path)))
        tmp(path).replace(path)
    if getattr(model, "replay_buffer", None) is not None:
        path = checkpoint_file(run_dir, "replay_buffer", n)
        model.save_replay_buffer(tmp(path))
        tmp(path).replace(path)
    checkpoint_file(run_dir, "state", n).write_text(json.dumps({"wall_time_s": wall_time_s}) + "\n")
    tmp(final).replace(final)
    if keep is not None:
        _prune_checkpoints(run_dir, keep)
    return final


def _truncate_log(path: Path, steps: int, column: str | None = None) -> None:
    """Drop the rows of a CSV log written after ``steps`` (they belong to lost progress).

    ``column`` names the step column (default: the first); rows without a number there
    (SB3's ``progress.csv`` leaves cells empty) count as step -1 and are kept.
    """
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    if not lines:
        path.unlink()
        return
    header = lines[0].rstrip("\n").split(",")
    if column is not None and column not in header:
        return
    col = 0 if column is None else header.index(column)

    def step(line: str) -> float:
        cells = line.rstrip("\n").split(",")
        try:
            return float(cells[col])
        except (IndexError, ValueError):
            return -1.0

    keep = [lines[0]] + [ln for ln in lines[1:] if ln.strip() and step(ln) <= steps]
    if len(keep) == len(lines):
        return
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("".join(keep))
    tmp.replace(path)


def _truncate_tensorboard(tb: Path, steps: int) -> None:
    """Drop the TensorBoard events and ``progress.csv`` rows logged after ``steps`` (lost
    progress, e.g. after SIGKILL), so the resumed segment does not overlap them."""
    if not tb.is_dir():
        return
    from tensorboard.backend.event_processing.event_file_loader import RawEventFileLoader
    from tensorboard.compat.proto import event_pb2
    from tensorboard.summary.writer.record_writer import RecordWriter

    for f in sorted(tb.rglob("events.out.tfevents.*")):
        records = list(RawEventFileLoader(str(f)).Load())
        keep = [r for r in records if event_pb2.Event.FromString(r).step <= steps]
        if len(keep) == len(records):
            continue
        tmp = f.with_name(f".{f.name}.tmp")
        with tmp.open("wb") as fh:
            writer = RecordWriter(fh)
            for r in keep:
                writer.write(r)
            writer.flush()
        tmp.replace(f)
    for f in tb.rglob("progress.csv"):
        _truncate_log(f, steps, "time/total_timesteps")


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped by a signal after writing a checkpoint; ``signum`` is the signal
    (SIGINT or SIGTERM), so that the CLI can exit with ``128 + signum``."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


class _StopRequested(Exception):
    """Raised at a rollout boundary after a first Ctrl-C / SIGTERM."""


def _stop_callback():
    from stable_baselines3.common.callbacks import BaseCallback

    class StopAtRolloutStart(BaseCallback):
        """Ends training at the start of the next rollout once ``requested`` is set: there
        every collected transition is stored (replay buffer) and the step count is exact."""

        requested = False

        def _on_rollout_start(self) -> None:
            if self.requested:
                raise _StopRequested

        def _on_step(self) -> bool:
            return True

    return StopAtRolloutStart()


@contextlib.contextmanager
def _graceful_signals(stopper):
    """First SIGINT/SIGTERM: stop at the next rollout boundary; second SIGINT: at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        if stopper.requested:
            raise KeyboardInterrupt
        stopper.requested = True
        stopper.signum = signum
        name = signal.Signals(signum).name
        print(
            f"\n{name} received: stopping at the end of the current rollout to write a "
            f"checkpoint (send {name} again to stop now)",
            file=sys.stderr,
        )

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` returns: the run directory and its summary (``trained`` False
    when a resume found the run already complete and did nothing)."""

    run_dir: Path
    summary: dict[str, Any]
    trained: bool = True


def _plot_curve(run_dir: Path, pass_limit_m: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_p) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ep = np.genfromtxt(run_dir / "episodes.csv", delimiter=",", names=True, ndmin=1)
    ev = np.genfromtxt(run_dir / "eval.csv", delimiter=",", names=True, ndmin=1)
    if ep.size:
        ax_r.plot(
            ep["steps"], ep["episode_reward"], ".", ms=2, alpha=0.4, label="training episodes"
        )
        ax_p.plot(ep["steps"], ep["peak_dy_S_m"], ".", ms=2, alpha=0.4, label="training episodes")
    if ev.size:
        ax_r.plot(ev["steps"], ev["mean_reward"], "o-", label="evaluation (fixed seeds), mean")
        ax_p.plot(ev["steps"], ev["max_peak_dy_S_m"], "o-", label="evaluation, max over episodes")
    if pass_limit_m is not None:
        label = f"pass limit {pass_limit_m:g} m (the evaluation's)"
        ax_p.axhline(pass_limit_m, color="k", ls="--", lw=1, label=label)
    ax_r.set_ylabel("episode reward [-]")
    ax_p.set_ylabel("peak |Δy_S| [m]")
    ax_p.set_xlabel("environment steps")
    ax_p.set_yscale("log")
    for ax in (ax_r, ax_p):
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # a run too short for an episode has none
            ax.legend(fontsize=8)
    fig.suptitle(f"Training curve: {run_dir.name}")
    fig.tight_layout()
    fig.savefig(run_dir / "training_curve.png", dpi=100)
    plt.close(fig)


def _write_yaml(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(yaml.safe_dump(data, sort_keys=False))
    tmp.replace(path)


def _observed(cfg: TrainConfig) -> tuple[str, ...]:
    """The signals the training env observes (its scenario with the env kwargs)."""
    from lanekeep_env.scenarios import get_scenario

    return get_scenario(cfg.scenario, **cfg.env).observe


def _attach_loop(model, cfg: TrainConfig, *, pretrain: bool):
    """Give ``model`` (LoopPPO / LoopSAC) its loop regularizer; return the audit function
    of the evaluation callback (the loop's worst values at the current weights)."""
    from lanekeep_env.params import SensorGeometry

    from .loop_loss import LoopSpec
    from .loop_training import LoopRegularizer, audit_summary, meets

    env = make_env(cfg.scenario, cfg.env)
    u = env.unwrapped
    reg = LoopRegularizer(
        model,
        cfg.algo,
        LoopSpec.from_dict(cfg.loop),
        u.observation_builder,
        SensorGeometry(d_s=u.scenario.d_s, d_t=u.scenario.d_t),
        u.delta_max,
        pretrain=pretrain,
    )
    env.close()
    model.loop_regularizer = reg
    reg.install()

    def audit() -> dict[str, float]:
        summary = audit_summary(reg.metrics())
        return {**summary, "meets_loop_requirements": float(meets(summary, reg.spec.requirements))}

    return audit


def _load_checkpoint(cls, cfg: TrainConfig, out: Path, steps_done: int, path: Path, venv_raw):
    from stable_baselines3.common.vec_env import VecNormalize

    def load(kind: str, what):
        f = path if kind == "model" else checkpoint_file(out, kind, steps_done)
        try:
            return what(f)
        except Exception as exc:  # a truncated, missing or foreign file: name that file
            raise ValueError(
                f"--resume: corrupt checkpoint file {f} ({type(exc).__name__}: {exc}); "
                f"delete the checkpoint {path.name} (and its files) to resume from an earlier one"
            ) from None

    venv = load("vecnormalize", lambda f: VecNormalize.load(str(f), venv_raw))
    model = load("model", lambda f: cls.load(f, env=venv, device="cpu"))
    if cfg.algo in _OFF_POLICY:
        load("replay_buffer", model.load_replay_buffer)
    state = load("state", lambda f: json.loads(f.read_text()))
    try:
        wall = float(state["wall_time_s"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(
            f"--resume: corrupt checkpoint file {checkpoint_file(out, 'state', steps_done)}"
        ) from None
    if int(model.num_timesteps) != steps_done:
        raise ValueError(
            f"--resume: corrupt checkpoint {path}: it holds {model.num_timesteps} steps, "
            f"its name says {steps_done}"
        )
    return model, wall


def train(
    cfg: TrainConfig,
    out: Path,
    *,
    resume: bool = False,
    progress: bool = True,
    args: dict[str, Any] | None = None,
    command: str | None = None,
    extra_callbacks: list | None = None,
) -> TrainResult:
    """Train (or resume) a run in ``out``; see the module docstring for what it writes.

    Parameters
    ----------
    cfg : TrainConfig
        The resolved configuration (``config.yml`` of the run).
    out : Path
        Run directory: must not exist, unless ``resume``.
    resume : bool
        Continue the run in ``out`` from its newest checkpoint (step count, VecNormalize
        statistics and, off-policy, the replay buffer); only ``cfg.steps`` may differ from
        the saved config.
    progress : bool
        Show the progress bar.
    args, command : dict, str
        Recorded as ``args.yml`` and ``command.txt``.
    extra_callbacks : list of BaseCallback
        Appended to lanekeep's callbacks (tests use one to interrupt a run).

    Raises
    ------
    ValueError
        ``out`` exists and ``resume`` is False; ``resume`` without a run in ``out``; a
        config differing from the saved one; a corrupt checkpoint; a bad env kwarg or
        hyperparameter value (all checked before anything is written; a new run directory
        is removed again if building the model fails).
    KeyboardInterrupt
        After writing a checkpoint when training is interrupted. A first Ctrl-C (SIGINT) or
        SIGTERM stops at the next rollout boundary (every collected transition in the replay
        buffer, the step count exact); a second Ctrl-C stops at once (an off-policy
        checkpoint may then miss the last transition). After SIGKILL, ``--resume`` continues
        from the last periodic checkpoint and drops the log rows written after it.
    """
    from studies.output import check_writable

    check_writable(out)
    out = Path(out)
    with locked(out):
        new = not resume and not out.exists()  # with the lock held: this call makes the run
        try:
            return _train(
                cfg,
                out,
                resume=resume,
                progress=progress,
                args=args,
                command=command,
                extra_callbacks=extra_callbacks,
            )
        except Exception as exc:
            # a new run that failed before its first checkpoint or model: removed (the
            # parents made for it go with the lock, while they are empty)
            removed = new and out.exists() and not _has_results(out)
            if removed:
                shutil.rmtree(out, ignore_errors=True)
            diverged = _divergence(exc)
            if diverged is None:
                raise
            where = f"{out} was removed" if removed else f"{out} keeps its checkpoints"
            raise ValueError(f"{diverged} ({where})") from None


def _has_results(out: Path) -> bool:
    """Whether a run directory holds something to resume or use: a checkpoint or a model."""
    return latest_checkpoint(out) is not None or (out / "model.zip").exists()


def _steps_per_collection(model) -> tuple[int, str] | None:
    """Env steps that SB3's ``learn`` collects between its checks of the step budget, and
    what they are: a rollout of ``n_steps`` per env (on-policy), or ``train_freq`` steps of
    every env (off-policy, counted in steps); None if counted in episodes."""
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    n = int(model.n_envs)
    if isinstance(model, OnPolicyAlgorithm):
        return int(model.n_steps) * n, f"whole rollouts of n_steps {model.n_steps} x {n} envs"
    freq = getattr(model, "train_freq", None)
    if freq is not None and getattr(freq.unit, "value", None) == "step":
        return int(freq.frequency) * n, f"train_freq {freq.frequency} x {n} envs"
    return None


def _divergence(exc: BaseException) -> str | None:
    """The message for a training that diverged (torch's check of the policy's action
    distribution found NaN: its parameters or the normalized observations are not finite),
    or None for any other error."""
    text = str(exc)
    if (
        isinstance(exc, ValueError)
        and text.startswith("Expected parameter")
        and ("invalid values" in text)
    ):
        return (
            "training diverged: the policy's action distribution became NaN (try a lower "
            "learning_rate or other --params)"
        )
    if isinstance(exc, ValueError) and text.startswith("action must be finite"):  # TD3
        return (
            "training diverged: the policy's actions became NaN or infinite (try a lower "
            "learning_rate or other --params)"
        )
    return None


def _train(
    cfg: TrainConfig,
    out: Path,
    *,
    resume: bool,
    progress: bool,
    args: dict[str, Any] | None,
    command: str | None,
    extra_callbacks: list | None,
) -> TrainResult:
    """:func:`train`, with the run directory's lock held."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    from lanekeep_env.serialize import jsonify

    from .callbacks import (
        CheckpointCallback,
        EpisodeLogCallback,
        FixedSeedEvalCallback,
        ProgressCallback,
    )

    out = Path(out)
    if cfg.loop:
        from .loop_training import loop_class

        cls = loop_class(cfg.algo)
    else:
        cls = algo_class(cfg.algo)
    if cfg.steps <= 0:
        raise ValueError(f"--steps must be > 0, got {cfg.steps}")
    if resume:
        saved = load_run_config(out)
        if saved.to_dict() | {"steps": cfg.steps} != cfg.to_dict():
            raise ValueError(
                f"--resume: the config differs from the one saved in {out / 'config.yml'} "
                "(only --steps may change on resume)"
            )
    elif out.exists():
        raise ValueError(f"--out {out} exists; pass --resume to continue it or choose a new path")

    torch.set_num_threads(1)
    set_random_seed(cfg.seed)
    make_env(cfg.scenario, cfg.env).close()  # validates the env kwargs before writing anything
    eval_env_factory(cfg)().close()

    ck = latest_checkpoint(out) if resume else None
    if resume and (out / "summary.json").is_file():
        try:
            summary = json.loads((out / "summary.json").read_text())
            done = int(summary["steps"])
        except (ValueError, KeyError, TypeError):
            raise ValueError(f"--resume: {out / 'summary.json'} is corrupt") from None
        if cfg.steps <= done:  # decided before anything is touched
            print(
                f"--resume: {out} is already complete at {done} steps (--steps {cfg.steps}): "
                "nothing to do",
                file=sys.stderr,
            )
            return TrainResult(out, summary, trained=False)
    wall_before = 0.0
    venv_raw = make_training_env(cfg)
    if ck is not None:
        model, wall_before = _load_checkpoint(cls, cfg, out, *ck, venv_raw)
        steps_done = ck[0]
    else:
        steps_done = 0
        venv = VecNormalize(
            venv_raw, norm_obs=True, norm_reward=True, gamma=cfg.hyperparams.get("gamma", 0.99)
        )
        try:
            model = cls(
                "MlpPolicy",
                venv,
                seed=cfg.seed,
                device="cpu",
                verbose=0,
                **sb3_hyperparams(cfg.hyperparams, _observed(cfg)),
            )
        except (AssertionError, TypeError, ValueError) as exc:
            raise ValueError(f"--params: {cfg.algo} rejects the hyperparameters: {exc}") from None

    if resume:
        # model.zip, vecnormalize.pkl and summary.json stay until their replacements are
        # written at the end (each renamed into place): an interrupted resume leaves the run
        # as it was after its last completed training.
        for name in ("episodes.csv", "eval.csv"):
            _truncate_log(out / name, steps_done)
        _truncate_tensorboard(out / "tb", steps_done)
        if steps_done == 0:
            shutil.rmtree(out / "best", ignore_errors=True)
        changed = record_resume(out / "versions.json", steps_done)
        if changed:
            print(
                f"warning: resuming {out} at step {steps_done} with other versions or hardware "
                f"than the run was started with ({', '.join(changed)}; versions.json "
                "'resumed'): the run is no longer reproducible from its seed alone",
                file=sys.stderr,
            )
    else:
        tmp = out.with_name(f".{out.name}.partial")
        try:
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
            _write_yaml(tmp / "config.yml", cfg.to_dict())
            _write_yaml(tmp / "args.yml", args or {})
            (tmp / "command.txt").write_text((command or " ".join(sys.argv)) + "\n")
            (tmp / "versions.json").write_text(json.dumps(versions(), indent=2) + "\n")
            tmp.rename(out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)  # the parents the lock made: locked() removes
            raise

    model.set_logger(
        configure(str(out / "tb" / f"from_{steps_done}_steps"), ["csv", "tensorboard"])
    )
    eval_seeds = [cfg.seed * 1000 + 100_000 + i for i in range(cfg.eval_episodes)]
    t0 = time.perf_counter()

    def elapsed() -> float:
        return wall_before + time.perf_counter() - t0

    audit = _attach_loop(model, cfg, pretrain=ck is None) if cfg.loop else None
    evaluator = FixedSeedEvalCallback(
        eval_env_factory(cfg),
        eval_seeds,
        cfg.eval_freq,
        out / "best",
        out / "eval.csv",
        audit=audit,
        make_vec_env=eval_vec_env_factory(cfg),
    )
    callbacks = [
        EpisodeLogCallback(out / "episodes.csv"),
        evaluator,
        CheckpointCallback(
            cfg.eval_freq, lambda m: _save_checkpoint(m, out, elapsed(), cfg.keep_checkpoints)
        ),
    ]
    bar = ProgressCallback(cfg.steps) if progress else None
    if bar is not None:
        callbacks.append(bar)
    callbacks.extend(extra_callbacks or [])
    stopper = _stop_callback()
    callbacks.insert(0, stopper)

    remaining = cfg.steps - int(model.num_timesteps)
    block, what = _steps_per_collection(model) or (0, "")
    if remaining > 0 and block and remaining % block:
        total = int(model.num_timesteps) + -(-remaining // block) * block
        print(
            f"note: {cfg.algo} collects {block} env steps at a time ({what}): "
            f"it trains to {total} steps, not --steps {cfg.steps}",
            file=sys.stderr,
        )
    if remaining <= 0:  # the newest checkpoint already reached --steps: only finish the run
        evaluator.init_callback(model)
    else:
        try:
            with _graceful_signals(stopper):
                model.learn(
                    total_timesteps=remaining,
                    callback=CallbackList(callbacks),
                    reset_num_timesteps=False,
                    progress_bar=False,
                )
        except (KeyboardInterrupt, _StopRequested):
            if bar is not None:
                bar.close()
            path = _save_checkpoint(model, out, elapsed(), cfg.keep_checkpoints)
            print(
                f"\ninterrupted at {model.num_timesteps} steps: checkpoint {path} written; "
                "continue with --resume",
                file=sys.stderr,
            )
            raise TrainingInterrupted(getattr(stopper, "signum", signal.SIGINT)) from None
    wall = elapsed()

    vn = model.get_vec_normalize_env()
    model.save(out / ".model.zip")
    vn.save(str(out / ".vecnormalize.pkl"))
    (out / ".model.zip").replace(out / "model.zip")
    (out / ".vecnormalize.pkl").replace(out / "vecnormalize.pkl")
    final_eval = evaluator.evaluate()
    if audit is not None:  # margin-aware: the final model competes for best/ too
        evaluator.offer(final_eval)
    if not (out / "best" / "model.zip").exists():
        (out / "best").mkdir(exist_ok=True)
        shutil.copy2(out / "model.zip", out / "best" / "model.zip")
        shutil.copy2(out / "vecnormalize.pkl", out / "best" / "vecnormalize.pkl")
    try:
        limit = evaluator.pass_limit_m()
    except ValueError:  # the evaluation's scenario states no pass limit: no line
        limit = None
    _plot_curve(out, limit)
    summary = {
        "algo": cfg.algo,
        "scenario": cfg.scenario,
        "preset": cfg.preset,
        "seed": cfg.seed,
        "steps": int(model.num_timesteps),
        "n_envs": cfg.n_envs,
        "vec_env": cfg.vec_env,
        "wall_time_s": round(wall, 3),
        "eval_scenario": cfg.eval_scenario or cfg.scenario,
        "eval_seeds": eval_seeds,
        "final_eval": final_eval,
        "best_eval": evaluator.best_row,
    }
    tmp_summary = out / ".summary.json"
    tmp_summary.write_text(json.dumps(jsonify(summary), indent=2) + "\n")  # inf -> null
    tmp_summary.replace(out / "summary.json")
    return TrainResult(out, summary)
