"""``lanekeep train`` end to end: short trainings (a few thousand steps), resume, determinism,
the deployed policy rebuilt from the run directory, and every bad input.

Episodes are shortened to 200 steps (4 s) so that evaluations stay cheap.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
import yaml
from run_helpers import PPO_ARGS, snapshot
from stable_baselines3.common.callbacks import BaseCallback

from agents.config import resolve_config
from agents.run_dir import latest_checkpoint, make_env
from agents.train import train
from studies.cli import main

_snapshot = snapshot


def test_cli_writes_complete_run_directory(ppo_run: Path) -> None:
    for name in [
        "config.yml",
        "args.yml",
        "command.txt",
        "versions.json",
        "model.zip",
        "vecnormalize.pkl",
        "best/model.zip",
        "best/vecnormalize.pkl",
        "episodes.csv",
        "eval.csv",
        "training_curve.png",
        "summary.json",
    ]:
        assert (ppo_run / name).is_file(), name
    assert list((ppo_run / "tb").rglob("events.out.tfevents.*"))
    steps, _ = latest_checkpoint(ppo_run)
    assert steps == 2048 and (ppo_run / "checkpoints" / "vecnormalize_2048_steps.pkl").exists()
    # the saved config is the resolved one, seed included
    cfg = yaml.safe_load((ppo_run / "config.yml").read_text())
    expected = resolve_config(
        algo="ppo",
        scenario="nominal",
        preset="small",
        steps=2048,
        seed=3,
        n_envs=2,
        env_kwargs={"episode_steps": 200, "event_time_range": [0.5, 3.0]},
        eval_episodes=2,
        eval_freq=1024,
    )
    assert cfg == expected.to_dict()
    versions = json.loads((ppo_run / "versions.json").read_text())
    assert versions["stable_baselines3"] and versions["torch"] and "git_commit" in versions
    summary = json.loads((ppo_run / "summary.json").read_text())
    assert summary["steps"] == 2048 and summary["seed"] == 3 and summary["algo"] == "ppo"
    assert summary["final_eval"]["episodes"] == 2 and summary["wall_time_s"] > 0
    # the curve: one row per finished training episode, one per evaluation (1024, 2048)
    ev = np.genfromtxt(ppo_run / "eval.csv", delimiter=",", names=True)
    assert list(ev["steps"]) == [1024, 2048]
    ep = np.genfromtxt(ppo_run / "episodes.csv", delimiter=",", names=True)
    assert ep.size >= 2 and np.all(np.diff(ep["steps"]) >= 0) and ep["steps"][-1] <= 2048
    # raw returns (reward in (0, 1] per step); an episode lasts 200 steps unless it left
    # the lane (peak |dy_S| > 0.6 m)
    assert np.all((ep["episode_reward"] > 0) & (ep["episode_reward"] <= ep["episode_steps"]))
    assert np.all((ep["episode_steps"] == 200) | (ep["peak_dy_S_m"] > 0.6))
    assert np.all((ep["episode_steps"] < 200) | (ep["peak_dy_S_m"] <= 0.6))
    assert (ppo_run / "command.txt").read_text().startswith("lanekeep train")


def test_learned_controller_reproduces_sb3_actions(ppo_run: Path) -> None:
    """The deployed path rebuilt from the run directory (measurements -> own history ->
    normalization -> network -> scaling) gives exactly the SB3 model's actions."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.policy import LearnedController

    cfg = yaml.safe_load((ppo_run / "config.yml").read_text())
    env = make_env(cfg["scenario"], cfg["env"])
    model = PPO.load(ppo_run / "best" / "model.zip", device="cpu")
    vn = VecNormalize.load(str(ppo_run / "best" / "vecnormalize.pkl"), DummyVecEnv([lambda: env]))
    vn.training = False
    ctrl = LearnedController(ppo_run)
    u = env.unwrapped
    for seed in (11, 12):
        obs, info = env.reset(seed=seed)
        ctrl.reset(v=float(info["v"]), dt=u.dt)
        n = 0
        while True:
            a, _ = model.predict(vn.normalize_obs(obs), deterministic=True)
            delta = ctrl.act(info["measured"])
            assert delta == u.delta_max * float(np.clip(a[0], -1.0, 1.0)), n
            obs, _, terminated, truncated, info = env.step(a)
            assert info["delta_cmd"] == delta
            n += 1
            if terminated or truncated:
                break
        assert n > 10


def _weights(run: Path) -> dict[str, np.ndarray]:
    from stable_baselines3 import PPO

    state = PPO.load(run / "model.zip", device="cpu").policy.state_dict()
    return {k: v.numpy() for k, v in state.items()}


def _assert_same_run(a: Path, b: Path) -> None:
    """The same files (TensorBoard's aside), training and evaluation logs, final weights."""
    files = [{k for k in _snapshot(r) if not k.startswith("tb/")} for r in (a, b)]
    assert files[0] == files[1]
    for name in ("episodes.csv", "eval.csv"):
        assert (a / name).read_text() == (b / name).read_text(), name
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        np.testing.assert_array_equal(wa[k], wb[k], err_msg=k)


def test_same_seed_same_curve(ppo_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "again"
    assert main([*PPO_ARGS, "--out", str(out)]) == 0
    _assert_same_run(out, ppo_run)
    other = tmp_path / "seed4"
    args = [*PPO_ARGS, "--out", str(other), "--steps", "1024"]
    args[args.index("--seed") + 1] = "4"
    assert main(args) == 0
    first = (ppo_run / "episodes.csv").read_text().splitlines()[1:4]
    assert (other / "episodes.csv").read_text().splitlines()[1:4] != first


def test_batched_and_dummy_envs_give_the_same_run(ppo_run: Path, tmp_path: Path) -> None:
    """The compiled batch (default) and a DummyVecEnv of gymnasium-made, Monitor-wrapped
    single envs: the same run directory, episodes, evaluations and weights for a seed."""
    assert yaml.safe_load((ppo_run / "config.yml").read_text())["vec_env"] == "batched"
    out = tmp_path / "dummy"
    assert main([*PPO_ARGS, "--vec-env", "dummy", "--out", str(out)]) == 0
    assert yaml.safe_load((out / "config.yml").read_text())["vec_env"] == "dummy"
    _assert_same_run(out, ppo_run)


def test_batched_evaluation_equals_one_episode_after_the_other() -> None:
    """The evaluation's episodes side by side in the vector env give the numbers of the
    single env, one seed after the other (an elementwise law: no batched rounding)."""
    from agents.callbacks import evaluate_policy, evaluate_policy_batched
    from lanekeep_env.vector_env import LaneKeepVectorEnv

    kw = {"episode_steps": 200, "event_time_range": [0.5, 3.0], "observe": ["dy_S"]}
    seeds = [5, 9, 11]

    def law(obs: np.ndarray) -> np.ndarray:
        return np.clip(-0.5 * obs[..., :1], -1.0, 1.0).astype(np.float32)

    one = evaluate_policy(law, lambda: make_env("nominal", kw), seeds)
    side = evaluate_policy_batched(law, lambda n: LaneKeepVectorEnv(n, "nominal", **kw), seeds)
    assert side == one
    assert 0 < one["failures"] < one["episodes"] == 3  # episodes end both ways


def test_robust_preset_loop_trains_on_the_batched_env(tmp_path: Path) -> None:
    """Margin-aware training (the robust preset's loop section, LoopPPO) on the batched env:
    two short rollouts, the loop loss logged, the audit in eval.csv."""
    import csv

    cfg = resolve_config(
        algo="ppo",
        scenario="train",
        preset="robust",
        steps=2048,
        seed=0,
        params={"n_steps": 256},
        env_kwargs={"episode_steps": 200, "event_time_range": [0.5, 3.0]},
        eval_episodes=1,
        eval_freq=2048,
    )
    assert cfg.vec_env == "batched" and cfg.loop
    run = train(cfg, tmp_path / "run", progress=False).run_dir
    with (run / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    loop = cfg.loop
    assert [int(r["steps"]) for r in rows] == [2048]
    assert float(rows[0]["points"]) == len(loop["v"]) * len(loop["mu"]) * len(loop["actuator_hz"])
    assert "loop/total" in next((run / "tb").rglob("progress.csv")).read_text()


class _InterruptAt(BaseCallback):
    """Sends this process SIGINT (what Ctrl-C does) once ``steps`` env steps are done."""

    def __init__(self, steps: int, signum: int = signal.SIGINT) -> None:
        super().__init__()
        self.steps = steps
        self.signum = signum
        self.sent = False

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.steps and not self.sent:
            self.sent = True
            os.kill(os.getpid(), self.signum)
        return True


class _RecordStart(BaseCallback):
    """Records the step count and replay-buffer size when (re)training starts."""

    def _on_training_start(self) -> None:
        self.start_steps = int(self.model.num_timesteps)
        self.start_buffer = int(self.model.replay_buffer.size())

    def _on_step(self) -> bool:
        return True


def _sac_config(steps: int):
    return resolve_config(
        algo="sac",
        scenario="nominal",
        preset="small",
        steps=steps,
        seed=1,
        params={"learning_starts": 200, "policy_kwargs": {"net_arch": [16, 16]}},
        env_kwargs={"episode_steps": 200, "event_time_range": [0.5, 3.0]},
        eval_episodes=1,
        eval_freq=500,
    )


def test_resume_after_interrupt_keeps_steps_and_replay_buffer(tmp_path: Path) -> None:
    out = tmp_path / "sac"
    cfg = _sac_config(1200)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, out, progress=False, extra_callbacks=[_InterruptAt(700)])
    steps, _ = latest_checkpoint(out)
    assert steps == 700  # the interrupt wrote its own checkpoint
    assert (out / "checkpoints" / "replay_buffer_700_steps.pkl").exists()
    assert not (out / "summary.json").exists() and not (out / "model.zip").exists()
    rows_before = (out / "episodes.csv").read_text().splitlines()
    # a kill after the periodic checkpoint at 500: resume from it, later log rows dropped
    killed = tmp_path / "killed"
    shutil.copytree(out, killed)
    for p in (killed / "checkpoints").glob("*_700_steps.*"):
        p.unlink()
    rec = _RecordStart()
    with pytest.raises(KeyboardInterrupt):
        train(cfg, killed, resume=True, progress=False, extra_callbacks=[rec, _InterruptAt(600)])
    assert rec.start_steps == 500 and rec.start_buffer == 500
    assert latest_checkpoint(killed)[0] == 600

    def step_of(row: str) -> int:
        return int(row.split(",")[0])

    kept = [r for r in rows_before[1:] if step_of(r) <= 500]
    rows_killed = (killed / "episodes.csv").read_text().splitlines()[1:]
    assert rows_killed[: len(kept)] == kept
    assert all(500 < step_of(r) <= 600 for r in rows_killed[len(kept) :])
    # resuming without --resume is refused; with it, training continues from step 700
    with pytest.raises(ValueError, match="--resume"):
        train(cfg, out, progress=False)
    rec = _RecordStart()
    res = train(cfg, out, resume=True, progress=False, extra_callbacks=[rec])
    assert rec.start_steps == 700 and rec.start_buffer == 700
    assert res.summary["steps"] == 1200
    rows = (out / "episodes.csv").read_text().splitlines()
    assert rows[: len(rows_before)] == rows_before and len(rows) > len(rows_before)
    eval_steps = [int(r.split(",")[0]) for r in (out / "eval.csv").read_text().splitlines()[1:]]
    assert eval_steps == [500, 1000]
    # --resume through the CLI with more steps continues again
    assert main(["train", "--resume", "--out", str(out), "--steps", "1400", "--no-progress"]) == 0
    assert json.loads((out / "summary.json").read_text())["steps"] == 1400


def test_resume_of_a_batched_ppo_run(ppo_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(ppo_run, run)
    assert main(["train", "--resume", "--out", str(run), "--steps", "3072", "--no-progress"]) == 0
    assert json.loads((run / "summary.json").read_text())["steps"] == 3072
    assert latest_checkpoint(run)[0] == 3072
    ev = np.genfromtxt(run / "eval.csv", delimiter=",", names=True)
    assert list(ev["steps"]) == [1024, 2048, 3072]
    before = (ppo_run / "episodes.csv").read_text()
    after = (run / "episodes.csv").read_text()
    assert after.startswith(before) and len(after) > len(before)


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--algo", "dqn"], "--algo"),
        (["--preset", "huge"], "--preset"),
        (["--steps", "0"], "--steps"),
        (["--steps", "-5"], "--steps"),
        (["--params", "learning_rat:1e-3"], "learning_rat"),
        (["--params", "n_steps:0"], "--params"),
        (["--env-kwargs", "v_range:[40, 200]"], "v_range"),
        (["--env-kwargs", "colour:red"], "colour"),
    ],
)
def test_bad_input_clear_error_and_no_directory(
    extra: list[str], match: str, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "deep" / "run"
    args = [*PPO_ARGS, *extra, "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("lanekeep train: error:") and match in err
    assert not (tmp_path / "deep").exists()


def test_existing_out_without_resume(ppo_run: Path, tmp_path: Path, capsys) -> None:
    before = _snapshot(ppo_run)
    assert main([*PPO_ARGS, "--out", str(ppo_run)]) == 2
    assert "exists" in capsys.readouterr().err
    assert _snapshot(ppo_run) == before
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([*PPO_ARGS, "--out", str(empty)]) == 2
    assert "--resume" in capsys.readouterr().err


def test_resume_of_no_run(tmp_path: Path, capsys) -> None:
    assert main(["train", "--resume", "--out", str(tmp_path / "nothing")]) == 2
    assert "holds no run" in capsys.readouterr().err
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "config.yml").write_text("algo: [unclosed\n")
    assert main(["train", "--resume", "--out", str(tmp_path / "bad")]) == 2
    assert "corrupt run config" in capsys.readouterr().err


@pytest.mark.parametrize("victim", ["model", "vecnormalize"])
def test_corrupt_checkpoint_clear_error_nothing_changed(
    victim: str, ppo_run: Path, tmp_path: Path, capsys
) -> None:
    run = tmp_path / "run"
    shutil.copytree(ppo_run, run)
    suffix = "zip" if victim == "model" else "pkl"
    path = run / "checkpoints" / f"{victim}_2048_steps.{suffix}"
    path.write_bytes(path.read_bytes()[:100])  # truncated, as by a crash mid-write
    before = _snapshot(run)
    assert main(["train", "--resume", "--out", str(run), "--steps", "4096", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "corrupt checkpoint" in err and "model_2048_steps.zip" in err
    assert _snapshot(run) == before


def test_sigterm_writes_a_checkpoint_and_names_the_signal(tmp_path: Path, capsys) -> None:
    """SIGTERM stops at the next rollout boundary like Ctrl-C, says SIGTERM, and the
    exception carries the signal, so that the CLI exits 128 + 15 = 143."""
    from agents.train import TrainingInterrupted

    out = tmp_path / "sac"
    with pytest.raises(TrainingInterrupted) as exc:
        train(
            _sac_config(1200),
            out,
            progress=False,
            extra_callbacks=[_InterruptAt(400, signal.SIGTERM)],
        )
    assert exc.value.signum == signal.SIGTERM
    assert "SIGTERM received" in capsys.readouterr().err
    assert latest_checkpoint(out)[0] == 400
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is restored


def test_training_curve_marks_the_evaluations_pass_limit(
    ppo_run: Path, tmp_path: Path, monkeypatch
) -> None:
    """The training curve's limit line is the pass limit it is given (the evaluation's
    scenario limit), not a fixed 0.15 m."""
    import matplotlib.figure

    from agents.train import _plot_curve

    for name in ("episodes.csv", "eval.csv"):
        shutil.copy2(ppo_run / name, tmp_path / name)
    figs = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, *a, **k: figs.append(fig))
    _plot_curve(tmp_path, 0.27)
    (fig,) = figs
    limits = [ln for ln in fig.axes[1].get_lines() if "pass limit" in ln.get_label()]
    assert len(limits) == 1 and limits[0].get_ydata()[0] == 0.27
    assert "0.27 m" in limits[0].get_label()


class _PoisonAt(BaseCallback):
    """Sets the policy's action head to NaN once ``steps`` env steps are done (a diverged
    training), or raises ``error`` there."""

    def __init__(self, steps: int, error: Exception | None = None) -> None:
        super().__init__()
        self.steps, self.error = steps, error

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.steps:
            if self.error is not None:
                raise self.error
            import torch

            with torch.no_grad():
                self.model.policy.action_net.weight.fill_(float("nan"))
        return True


def _ppo_config(steps: int, eval_freq: int):
    return resolve_config(
        algo="ppo",
        scenario="nominal",
        preset="small",
        steps=steps,
        seed=2,
        n_envs=2,
        params={"n_steps": 128, "batch_size": 128},
        env_kwargs={"episode_steps": 200, "event_time_range": [0.5, 3.0]},
        eval_episodes=1,
        eval_freq=eval_freq,
    )


def test_diverged_training_is_named_and_a_new_run_without_checkpoint_removed(
    tmp_path: Path,
) -> None:
    out = tmp_path / "a" / "run"
    with pytest.raises(ValueError, match=r"training diverged: .*NaN.*was removed") as exc:
        train(_ppo_config(1024, 5000), out, progress=False, extra_callbacks=[_PoisonAt(300)])
    assert "tensor" not in str(exc.value)  # one line, not torch's dump of the tensors
    assert list(tmp_path.iterdir()) == []  # the parent it made too, and no lock file


def test_failed_training_keeps_a_run_that_has_checkpoints(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="disk full"):
        train(
            _ppo_config(1024, 256),
            out,
            progress=False,
            extra_callbacks=[_PoisonAt(700, RuntimeError("disk full"))],
        )
    assert latest_checkpoint(out)[0] == 512  # resumable
    res = train(_ppo_config(1024, 256), out, resume=True, progress=False)
    assert res.summary["steps"] == 1024


def test_a_failed_new_run_removes_only_itself(tmp_path: Path, monkeypatch) -> None:
    """The parent a failed run made is removed only while it is empty: a run another process
    started in it meanwhile stays, checkpoints and all."""
    import agents.train as tr

    def fail_after_a_sibling(cfg, out, **kw):
        out.mkdir(parents=True)
        (out / "config.yml").write_text("partial")
        sibling = out.parent / "run2" / "checkpoints"
        sibling.mkdir(parents=True)
        (sibling / "model_5000_steps.zip").write_text("theirs")
        raise RuntimeError("boom")

    monkeypatch.setattr(tr, "_train", fail_after_a_sibling)
    with pytest.raises(RuntimeError, match="boom"):
        train(_ppo_config(256, 256), tmp_path / "exp" / "run1", progress=False)
    assert sorted(p.name for p in (tmp_path / "exp").iterdir()) == ["run2"]
    assert (tmp_path / "exp" / "run2" / "checkpoints" / "model_5000_steps.zip").is_file()


def test_a_failure_after_the_model_is_written_keeps_the_run(tmp_path: Path, monkeypatch) -> None:
    """A run shorter than eval_freq has no checkpoint; a failure after its model.zip is
    written (here: the training curve) keeps the trained model."""
    import agents.train as tr

    def no_plot(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(tr, "_plot_curve", no_plot)
    out = tmp_path / "run"
    with pytest.raises(OSError, match="No space"):
        train(_ppo_config(256, 5000), out, progress=False)
    assert (out / "model.zip").is_file() and latest_checkpoint(out) is None


def test_a_scenario_without_pass_limit_trains_and_plots_no_limit(tmp_path: Path) -> None:
    cfg = _ppo_config(256, 5000)
    cfg.env["dy_limit_m"] = None
    res = train(cfg, tmp_path / "run", progress=False)
    assert res.summary["steps"] == 256 and (tmp_path / "run" / "training_curve.png").is_file()


def test_off_policy_rounding_note_counts_train_freq(tmp_path: Path, capsys) -> None:
    """SAC collects train_freq steps of every env at a time: 5 x 3 envs = 15."""
    cfg = resolve_config(
        algo="sac",
        scenario="nominal",
        preset="small",
        steps=100,
        seed=1,
        n_envs=3,
        params={"learning_starts": 50, "train_freq": 5, "policy_kwargs": {"net_arch": [8]}},
        env_kwargs={"episode_steps": 100, "event_time_range": [0.5, 1.5]},
        eval_episodes=1,
        eval_freq=5000,
    )
    res = train(cfg, tmp_path / "sac", progress=False)
    err = capsys.readouterr().err
    assert "collects 15 env steps at a time (train_freq 5 x 3 envs)" in err, err
    assert "trains to 105 steps" in err and res.summary["steps"] == 105
