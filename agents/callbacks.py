"""Training callbacks, one job each: progress bar, episode log, fixed-seed evaluation.

All of them report the per-episode peak |dy_S| (true lateral displacement at the sensor
[m], the env's ``info["dy_S"]``), the number the nominal requirement bounds (0.15 m).
"""

from __future__ import annotations

import csv
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

__all__ = [
    "CheckpointCallback",
    "EpisodeLogCallback",
    "FixedSeedEvalCallback",
    "ProgressCallback",
    "evaluate_policy",
    "evaluate_policy_batched",
]


def _finished(dones, infos) -> list[tuple[float, int, float]]:
    """(raw return, length [steps], peak |dy_S| [m]) of the episodes that ended this step.

    From the episode records ``info["episode"]`` of the training envs
    (:func:`agents.run_dir.make_training_env`: SB3's ``Monitor`` record plus
    ``peak_dy_S_m``); the ``rewards`` of the rollout are VecNormalize-scaled.
    """
    finished = []
    for i in np.flatnonzero(dones).tolist():
        ep = infos[i].get("episode")
        if ep is None or "peak_dy_S_m" not in ep:
            raise RuntimeError(
                "training envs must give episode records with peak_dy_S_m "
                "(agents.run_dir.make_training_env)"
            )
        finished.append((float(ep["r"]), int(ep["l"]), float(ep["peak_dy_S_m"])))
    return finished


class ProgressCallback(BaseCallback):
    """A tqdm progress bar over the total steps with the mean episode reward and peak |dy_S|
    of the last 20 training episodes."""

    def __init__(self, total_steps: int, window: int = 20) -> None:
        super().__init__()
        self.total_steps = int(total_steps)
        self._recent: deque[tuple[float, float]] = deque(maxlen=window)
        self._bar = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self._bar = tqdm(
            total=self.total_steps,
            initial=int(self.model.num_timesteps),
            unit="step",
            desc="train",
            dynamic_ncols=True,
            mininterval=0.5,
        )

    def _on_step(self) -> bool:
        done = _finished(self.locals["dones"], self.locals["infos"])
        self._recent.extend(done)
        if self._bar is not None:
            if done and self._recent:
                r = np.mean([x[0] for x in self._recent])
                p = np.mean([x[2] for x in self._recent])
                self._bar.set_postfix_str(f"reward {r:.1f}  peak|dy_S| {p:.3f} m", refresh=False)
            # update() redraws at most every mininterval seconds
            self._bar.update(min(int(self.model.num_timesteps), self.total_steps) - self._bar.n)
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        """Close the bar (also after an interrupt, when SB3 skips ``_on_training_end``)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class EpisodeLogCallback(BaseCallback):
    """Appends every finished training episode to a CSV: steps, raw return, length [steps],
    peak |dy_S| [m]."""

    FIELDS = ("steps", "episode_reward", "episode_steps", "peak_dy_S_m")

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = Path(path)

    def _on_training_start(self) -> None:
        if not self.path.exists():
            with self.path.open("w", newline="") as fh:
                csv.writer(fh, lineterminator="\n").writerow(self.FIELDS)

    def _on_step(self) -> bool:
        done = _finished(self.locals["dones"], self.locals["infos"])
        if done:
            with self.path.open("a", newline="") as fh:
                w = csv.writer(fh, lineterminator="\n")
                for reward, length, peak in done:
                    w.writerow(
                        [int(self.model.num_timesteps), f"{reward:.6g}", length, f"{peak:.6g}"]
                    )
        return True


def evaluate_policy(
    predict: Callable[[np.ndarray], np.ndarray],
    make_env: Callable[[], object],
    seeds: list[int],
) -> dict[str, float]:
    """Run one deterministic episode per seed; mean reward, mean/max peak |dy_S|, failures.

    ``predict`` maps a raw env observation to an action (normalization included).
    """
    rewards, peaks, fails = [], [], 0
    env = make_env()
    try:
        for seed in seeds:
            obs, info = env.reset(seed=int(seed))
            total, peak = 0.0, abs(float(info.get("dy_S", 0.0)))
            while True:
                obs, r, terminated, truncated, info = env.step(predict(obs))
                total += float(r)
                peak = max(peak, abs(float(info["dy_S"])))
                if terminated or truncated:
                    fails += int(terminated)
                    break
            rewards.append(total)
            peaks.append(peak)
    finally:
        env.close()
    return _evaluation(rewards, peaks, fails)


def _evaluation(rewards, peaks, failures: int) -> dict[str, float]:
    """The evaluation's numbers from the episodes' rewards and peak |dy_S| [m]."""
    return {
        "mean_reward": float(np.mean(rewards)),
        "mean_peak_dy_S_m": float(np.mean(peaks)),
        "max_peak_dy_S_m": float(np.max(peaks)),
        "failures": int(failures),
        "episodes": len(rewards),
    }


def evaluate_policy_batched(
    predict: Callable[[np.ndarray], np.ndarray],
    make_vec_env: Callable[[int], object],
    seeds: list[int],
) -> dict[str, float]:
    """:func:`evaluate_policy` with the episodes run side by side in one vector env.

    ``make_vec_env(n)`` returns a gymnasium ``VectorEnv`` of ``n`` envs whose
    ``reset(seed=[s_0, ...])`` gives env ``i`` the episode of a single env reset with
    ``s_i`` (:class:`lanekeep_env.vector_env.LaneKeepVectorEnv`); ``predict`` maps a batch of
    raw observations to a batch of actions. Each env counts until its first episode ends.
    The episodes, and so the result, are those of :func:`evaluate_policy` up to the float
    rounding of a batched network forward (about 1e-7 in an action).
    """
    n = len(seeds)
    venv = make_vec_env(n)
    try:
        obs, info = venv.reset(seed=[int(s) for s in seeds])
        total = np.zeros(n)
        peak = np.abs(np.asarray(info["dy_S"], dtype=float))
        running, failed = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
        while running.any():
            obs, r, terminated, truncated, info = venv.step(predict(obs))
            total[running] += r[running]
            np.maximum(peak, np.abs(info["dy_S"]), out=peak, where=running)
            failed |= running & terminated
            running &= ~(terminated | truncated)
    finally:
        venv.close()
    return _evaluation(total, peak, int(failed.sum()))


class FixedSeedEvalCallback(BaseCallback):
    """Every ``eval_freq`` steps, evaluate the deterministic policy on the same seeds and keep
    the best model with its normalization statistics in ``best_dir``.

    Best: without ``audit``, the highest mean reward. With ``audit`` (margin-aware training,
    a function returning the loop's worst values, :func:`agents.loop_training.audit_summary`),
    among the evaluations that meet the time-domain requirement (no lane departure and max
    peak |dy_S| <= ``dy_limit_m`` on the evaluation episodes; default None: the evaluation
    env's own scenario limit, :attr:`lanekeep_env.scenarios.Scenario.pass_limit_m`) those
    that also meet the loop
    requirements (``meets_loop_requirements``) first, then the highest worst disk margin
    ``worst_disk_alpha``; while none meets the time-domain requirement, the highest mean
    reward. With ``audit`` the final model of a run is a candidate too (:meth:`offer`).

    The episodes run one after the other in ``make_env()`` (:func:`evaluate_policy`), or
    side by side in ``make_vec_env(len(seeds))`` if given (:func:`evaluate_policy_batched`).
    Results are appended to ``log_path`` (CSV: steps, mean_reward, mean/max peak |dy_S|,
    failures, and with ``audit`` its summary and ``meets_requirement``) and to TensorBoard.
    """

    FIELDS = ("steps", "mean_reward", "mean_peak_dy_S_m", "max_peak_dy_S_m", "failures")
    AUDIT_FIELDS = (
        "meets_requirement",
        "meets_loop_requirements",
        "stable_points",
        "points",
        "worst_disk_alpha",
        "worst_phase_margin_deg",
        "worst_gain_margin_up_db",
        "worst_gain_margin_down_db",
        "least_damping",
        "worst_H_ratio",
        "worst_step_action",
    )

    def __init__(
        self,
        make_env: Callable[[], object],
        seeds: list[int],
        eval_freq: int,
        best_dir: Path,
        log_path: Path,
        audit: Callable[[], dict[str, float]] | None = None,
        dy_limit_m: float | None = None,
        make_vec_env: Callable[[int], object] | None = None,
    ) -> None:
        super().__init__()
        self.make_env = make_env
        self.make_vec_env = make_vec_env
        self.seeds = list(seeds)
        self.eval_freq = int(eval_freq)
        self.best_dir = Path(best_dir)
        self.log_path = Path(log_path)
        self.audit = audit
        self.dy_limit_m = None if dy_limit_m is None else float(dy_limit_m)
        self.fields = self.FIELDS + (self.AUDIT_FIELDS if audit is not None else ())
        self.best_key: tuple[float, float, float] = (-np.inf, -np.inf, -np.inf)
        #: The log row (dict) of the best evaluation so far, or None.
        self.best_row: dict[str, float] | None = None
        self._next = 0

    def pass_limit_m(self) -> float:
        """``dy_limit_m``, or the evaluation env's scenario pass limit [m] (read once)."""
        if self.dy_limit_m is None:
            env = self.make_env()
            try:
                self.dy_limit_m = float(env.unwrapped.scenario.pass_limit_m)
            finally:
                env.close()
        return self.dy_limit_m

    def _key(self, row: dict[str, float]) -> tuple[float, float, float]:
        """Ranking: with ``audit``, (time-domain requirement met, loop requirements met,
        worst disk alpha; the mean reward while the first is not met); else the reward."""
        if self.audit is None:
            return (0.0, 0.0, float(row["mean_reward"]))
        env = float(row["meets_requirement"])
        if not env:
            return (0.0, 0.0, float(row["mean_reward"]))
        return (env, float(row.get("meets_loop_requirements", 0.0)), float(row["worst_disk_alpha"]))

    def _on_training_start(self) -> None:
        self._next = (int(self.model.num_timesteps) // self.eval_freq + 1) * self.eval_freq
        if self.log_path.exists():
            with self.log_path.open() as fh:
                reader = csv.DictReader(fh)
                rows = [{k: float(v) for k, v in r.items()} for r in reader]
                header = tuple(reader.fieldnames or ())
            if header and header != self.fields:
                # a run written before a column was added: keep the file's columns
                missing = sorted(set(header) - set(self.fields))
                if missing or header[0] != "steps":
                    raise ValueError(f"{self.log_path}: unexpected columns {missing or header}")
                self.fields = header
            if rows:
                self.best_row = max(rows, key=self._key)
                self.best_key = self._key(self.best_row)
        else:
            with self.log_path.open("w", newline="") as fh:
                csv.writer(fh, lineterminator="\n").writerow(self.fields)

    def evaluate(self) -> dict[str, float]:
        vecnorm = self.model.get_vec_normalize_env()

        def predict(obs: np.ndarray) -> np.ndarray:
            o = vecnorm.normalize_obs(obs) if vecnorm is not None else obs
            action, _ = self.model.predict(o, deterministic=True)
            return action

        if self.make_vec_env is not None:
            res = evaluate_policy_batched(predict, self.make_vec_env, self.seeds)
        else:
            res = evaluate_policy(predict, self.make_env, self.seeds)
        if self.audit is not None:
            meets = res["failures"] == 0 and res["max_peak_dy_S_m"] <= self.pass_limit_m()
            res = {**res, "meets_requirement": float(meets), **self.audit()}
        return res

    def _on_step(self) -> bool:
        if self.model.num_timesteps < self._next:
            return True
        self._next += self.eval_freq
        res = self.evaluate()
        row = {"steps": float(self.model.num_timesteps)} | {
            k: float(res[k]) for k in self.fields[1:]
        }
        with self.log_path.open("a", newline="") as fh:
            csv.writer(fh, lineterminator="\n").writerow(
                [int(row["steps"])] + [row[k] for k in self.fields[1:]]
            )
        self.logger.record("eval/mean_reward", res["mean_reward"])
        self.logger.record("eval/max_peak_dy_S_m", res["max_peak_dy_S_m"])
        if self.audit is not None:
            for k in self.AUDIT_FIELDS:
                self.logger.record(f"audit/{k}", float(res[k]))
        self.offer(res)
        return True

    def offer(self, res: dict[str, float]) -> bool:
        """Make the current model the best one if ``res`` (its evaluation) ranks higher;
        True if it did. The final model of a run is offered too."""
        row = {"steps": float(self.model.num_timesteps)} | {
            k: float(res[k]) for k in self.fields[1:]
        }
        key = self._key(row)
        if key > self.best_key:
            self.best_key, self.best_row = key, row
            self.best_dir.mkdir(parents=True, exist_ok=True)
            self.model.save(self.best_dir / ".model.zip")
            vecnorm = self.model.get_vec_normalize_env()
            if vecnorm is not None:
                vecnorm.save(str(self.best_dir / ".vecnormalize.pkl"))
                (self.best_dir / ".vecnormalize.pkl").replace(self.best_dir / "vecnormalize.pkl")
            (self.best_dir / ".model.zip").replace(self.best_dir / "model.zip")
            return True
        return False


class CheckpointCallback(BaseCallback):
    """Calls ``save(model)`` (model, VecNormalize, replay buffer) once ``freq`` more env steps
    are done, so that ``--resume`` can continue from the newest checkpoint.

    It saves at the start of a rollout (and at the end of training), never in the middle of
    one: there every collected transition is in the replay buffer (off-policy) and no
    partial on-policy rollout is lost, so the checkpoint's step count is exact.
    """

    def __init__(self, freq: int, save: Callable[[object], object]) -> None:
        super().__init__()
        self.freq = int(freq)
        self.save = save
        self._next = 0

    def _on_training_start(self) -> None:
        self._next = (int(self.model.num_timesteps) // self.freq + 1) * self.freq

    def _maybe_save(self) -> None:
        if self.model.num_timesteps >= self._next:
            self._next = (int(self.model.num_timesteps) // self.freq + 1) * self.freq
            self.save(self.model)

    def _on_rollout_start(self) -> None:
        self._maybe_save()

    def _on_training_end(self) -> None:
        self._maybe_save()

    def _on_step(self) -> bool:
        return True
