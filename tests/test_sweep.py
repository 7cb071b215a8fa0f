"""``lanekeep sweep`` end to end: a small local sweep, its statistics against the cells'
own files, skipping complete cells, refusing another spec or a second writer, a real
signal followed by a resume, both HTML reports in headless Chromium, and (slow) the
2 algorithms x 3 seeds on the local and the Ray backend with equal results."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats as sps

from agents.run_lock import DirectoryLocked, locked
from studies.sweep import run_sweep

SHORT = {"episode_steps": 200, "event_time_range": [0.5, 3.0]}
SMALL = {
    "algos": ["ppo"],
    "presets": ["small"],
    "seeds": [0, 1],
    "steps": 1024,
    "env": SHORT,
    "classical": ["lqg"],
    "evaluation": {"scenario": "nominal", "episodes": 3, "seed": 5, "env": SHORT},
    "audit": {"v": [40], "mu": [0.5, 1.0], "actuator_hz": [5]},
}


def _write_spec(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def _snapshot(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("sweep")
    spec = _write_spec(root / "spec.yml", SMALL)
    res = run_sweep(spec, root / "out", workers=2, progress=False, reps=200)
    assert not res.outcome.failed and res.report is not None
    assert sorted(res.outcome.done) == [
        "classical-lqg",
        "ppo-small-train-seed0",
        "ppo-small-train-seed1",
    ]
    return spec, root / "out"


@pytest.mark.xdist_group("small_sweep")  # one worker builds the module fixture
def test_cells_hold_what_the_single_commands_write(small_sweep) -> None:
    _spec, out = small_sweep
    for cid in ("ppo-small-train-seed0", "ppo-small-train-seed1"):
        d = out / "cells" / cid
        summary = json.loads((d / "run" / "summary.json").read_text())
        assert summary["steps"] >= 1024 and summary["seed"] == int(cid[-1])
        for f in ("config.yml", "model.zip", "vecnormalize.pkl", "eval.csv"):
            assert (d / "run" / f).is_file()
        for f in (
            "evaluation/report.md",
            "evaluation/evaluation.json",
            "audit/report.md",
            "audit/audit.json",
            "audit/loops.json",
            "cell.json",
        ):
            assert (d / f).is_file(), f
        assert not (d / "progress.json").exists()
    assert not (out / "cells" / "classical-lqg" / "run").exists()
    assert (out / "spec.yml").is_file() and (out / "versions.json").is_file()


@pytest.mark.xdist_group("small_sweep")  # one worker builds the module fixture
def test_statistics_match_the_cells_files(small_sweep) -> None:
    _spec, out = small_sweep
    rep = json.loads((out / "report" / "report.json").read_text())
    stats = rep["statistics"]
    peaks, pms = [], []
    for seed in (0, 1):
        d = out / "cells" / f"ppo-small-train-seed{seed}"
        ev = json.loads((d / "evaluation" / "evaluation.json").read_text())
        assert ev["seed"] == 5 and ev["episodes"] == 3
        peaks += [e["peak_dy_m"] for e in ev["per_episode"][ev["controllers"][0]]]
        au = json.loads((d / "audit" / "audit.json").read_text())
        pms.append(
            min(0.0 if not p["stable"] else (p["phase_margin_deg"] or np.inf) for p in au["points"])
        )
    e = stats["learned"]["ppo/small/train"]
    assert e["peak_dy_m"]["iqm"] == pytest.approx(sps.trim_mean(peaks, 0.25))
    assert e["peak_dy_m"]["n_runs"] == 2 and e["peak_dy_m"]["n_tasks"] == 3
    assert e["worst_pm_deg"]["iqm"] == pytest.approx(np.mean(pms))  # IQM of two values
    lqg = json.loads((out / "cells" / "classical-lqg" / "audit" / "audit.json").read_text())
    c = stats["classical"]["lqg"]["worst_pm_deg"]
    assert c["exact"] and c["iqm"] == pytest.approx(
        min(p["phase_margin_deg"] for p in lqg["points"])
    )
    assert "ppo/small/train vs lqg" in stats["improvement"]
    md = (out / "report" / "report.md").read_text()
    assert "ppo-small-train-seed1" in md and "../cells/classical-lqg/audit/report.md" in md
    html = (out / "report" / "report.html").read_text()
    assert "../cells/classical-lqg/audit/report.html" in html and "data:image/png;base64" in html
    assert (out / "cells" / "classical-lqg" / "audit" / "report.html").is_file()


@pytest.mark.xdist_group("small_sweep")  # one worker builds the module fixture
def test_rerun_skips_complete_cells_and_refuses_another_spec(small_sweep, tmp_path) -> None:
    spec, out = small_sweep
    before = _snapshot(out / "cells")
    res = run_sweep(spec, out, progress=False, reps=200)
    assert res.outcome.done == [] and len(res.skipped) == 3
    assert _snapshot(out / "cells") == before
    other = _write_spec(tmp_path / "other.yml", {**SMALL, "seeds": [0, 1, 2]})
    with pytest.raises(ValueError, match="holds a sweep of another spec"):
        run_sweep(other, out, progress=False)
    with locked(out), pytest.raises(DirectoryLocked, match="another lanekeep process"):
        run_sweep(spec, out, progress=False)
    assert _snapshot(out / "cells") == before


def _wait_for_training(cell: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        assert proc.poll() is None, proc.communicate()
        try:
            p = json.loads((cell / "progress.json").read_text())
        except (OSError, ValueError):
            p = None
        if p and p["phase"] == "train" and p["done"] > 0:
            return
        time.sleep(0.1)
    raise AssertionError("training did not start")


@pytest.mark.parametrize(
    "how",
    [
        # every process gets the signal at once (the train-side SIGINT path is in the default
        # suite through tests/test_train_interrupts.py): with the slow tests
        pytest.param("SIGINT to the process group", marks=pytest.mark.slow),
        "SIGTERM to the sweep",  # the sweep forwards it to its worker
    ],
)
def test_real_signal_then_resume(tmp_path: Path, how: str) -> None:
    data = {**SMALL, "seeds": [3], "steps": 8192, "classical": []}
    spec = _write_spec(tmp_path / "spec.yml", data)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "studies.cli",
        "sweep",
        str(spec),
        "--out",
        str(out),
        "--bootstrap-reps",
        "200",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    cell = out / "cells" / "ppo-small-train-seed3"
    _wait_for_training(cell, proc)
    if how.startswith("SIGINT"):  # what Ctrl-C in a terminal does: every process gets it
        os.killpg(proc.pid, signal.SIGINT)
        expected = 130
    else:  # kill PID: only the sweep gets it, and forwards it to its worker
        os.kill(proc.pid, signal.SIGTERM)
        expected = 143
    _stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == expected, err
    assert "run the same command again to resume" in err
    run = cell / "run"
    assert list((run / "checkpoints").glob("*.zip")), "no checkpoint written"
    assert not (run / "summary.json").exists() and not (out / "report").exists()

    res = run_sweep(spec, out, progress=False, reps=200)
    assert res.outcome.done == ["ppo-small-train-seed3"] and not res.outcome.failed
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] >= 8192
    raw = (run / "eval.csv").read_bytes()
    assert b"\r" not in raw
    steps = [int(float(line.split(",")[0])) for line in raw.decode().splitlines()[1:]]
    assert steps == sorted(set(steps)) and len(steps) >= 2  # no duplicated or reversed rows
    assert (out / "report" / "report.html").is_file()


# --------------------------------------------------------------------------- browser
def _chromium():
    path = shutil.which("chromium")
    driver = shutil.which("chromedriver")
    if path is None or driver is None:  # the browser tests are selected with -m browser
        pytest.fail(
            "chromium and chromedriver are required by the tests marked browser "
            "(apt-get install chromium chromium-driver)"
        )
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = path
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1280,1600",
    ):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(driver), options=opts)


def _check_page(driver, page: Path, shot: Path) -> None:
    import matplotlib.image as mpimg

    driver.get(page.resolve().as_uri())
    assert driver.execute_script("return document.readyState") == "complete"
    images = driver.execute_script(
        "return Array.from(document.images).map(i => [i.complete, i.naturalWidth, i.alt])"
    )
    assert images, f"{page}: no images"
    broken = [alt for complete, width, alt in images if not (complete and width > 0)]
    assert not broken, f"{page}: images that did not load: {broken}"
    errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, f"{page}: console errors {errors}"
    driver.save_screenshot(str(shot))
    pixels = mpimg.imread(shot)[..., :3]
    assert pixels.std() > 0.05, f"{page}: the screenshot is blank"
    assert (pixels.reshape(-1, 3) < 0.5).all(axis=1).mean() > 0.005  # some dark text/lines


@pytest.mark.browser
@pytest.mark.xdist_group("small_sweep")  # one worker builds the module fixture
def test_html_reports_render_in_headless_chromium(small_sweep, tmp_path: Path) -> None:
    from studies.cli import main

    _spec, out = small_sweep
    report = tmp_path / "report"
    assert (
        main(
            [
                "report",
                "lqg",
                "case1",
                "--out",
                str(report),
                "--episodes",
                "2",
                "--v",
                "40",
                "--mu",
                "0.5",
                "--actuator-hz",
                "5",
                "--no-margins",
                "--quiet",
            ]
        )
        == 0
    )
    html = (report / "report.html").read_text()
    assert html.count("data:image/png;base64") >= 4  # self-contained
    driver = _chromium()
    try:
        _check_page(driver, report / "report.html", tmp_path / "report.png")
        _check_page(driver, out / "report" / "report.html", tmp_path / "sweep.png")
        _check_page(
            driver, out / "cells" / "classical-lqg" / "audit" / "report.html", tmp_path / "cell.png"
        )
    finally:
        driver.quit()


# --------------------------------------------------------------------------- slow
# Seven cells (two algorithms x three seeds, and a classical law) at the small preset's own
# 3000 steps: what is compared is the two backends' cells, not what the agents learn.
SEVEN_CELLS = {
    "algos": ["ppo", "sac"],
    "presets": ["small"],
    "seeds": [0, 1, 2],
    "steps": 3000,
    "classical": ["lqg"],
    "evaluation": {"scenario": "nominal", "episodes": 5, "seed": 0},
    "audit": {"v": [40], "mu": [0.5, 1.0], "actuator_hz": [5, 10]},
}


def _results(out: Path) -> dict[str, tuple]:
    res = {}
    for d in sorted((out / "cells").iterdir()):
        au = json.loads((d / "audit" / "audit.json").read_text())
        au.pop("runtime_s")
        ev = (d / "evaluation" / "evaluation.json").read_text()
        summ = None
        if (d / "run").exists():
            s = json.loads((d / "run" / "summary.json").read_text())
            summ = (s["steps"], s["final_eval"], s["best_eval"])
        res[d.name] = (ev, au, summ)
    return res


@pytest.mark.slow
def test_seven_cells_on_both_backends_are_the_same(tmp_path: Path) -> None:
    spec = _write_spec(tmp_path / "spec.yml", SEVEN_CELLS)
    t0 = time.monotonic()
    local = run_sweep(spec, tmp_path / "local", workers=2, progress=True, reps=500)
    t_local = time.monotonic() - t0
    t0 = time.monotonic()
    ray_ = run_sweep(spec, tmp_path / "ray", backend="ray", workers=2, progress=True, reps=500)
    t_ray = time.monotonic() - t0
    print(f"local {t_local:.0f} s, ray {t_ray:.0f} s for 7 cells")
    assert not local.outcome.failed and not ray_.outcome.failed
    assert len(local.outcome.done) == len(ray_.outcome.done) == 7
    a, b = _results(tmp_path / "local"), _results(tmp_path / "ray")
    assert a.keys() == b.keys()
    for cid in a:
        assert a[cid] == b[cid], f"cell {cid} differs between the backends"
    sa = json.loads((tmp_path / "local" / "report" / "report.json").read_text())["statistics"]
    sb = json.loads((tmp_path / "ray" / "report" / "report.json").read_text())["statistics"]
    assert sa == sb


def test_unreachable_ray_cluster_names_the_address_and_leaves_nothing(
    tmp_path: Path, monkeypatch
) -> None:
    """A cluster that cannot be reached is an error naming --address, before the sweep
    directory (or its lock) is made."""
    import ray  # a test dependency (pyproject's "test" extra)

    def refuse(*args, **kwargs):
        raise ConnectionError("Could not find any running Ray instance.")

    monkeypatch.setattr(ray, "init", refuse)
    spec = _write_spec(tmp_path / "spec.yml", SMALL)
    match = r"--address 10\.0\.0\.9:6379: cannot connect.*running Ray"
    with pytest.raises(ValueError, match=match):
        run_sweep(spec, tmp_path / "out", backend="ray", address="10.0.0.9:6379", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.yml"]
