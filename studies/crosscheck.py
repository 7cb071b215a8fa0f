"""Cross-check on highway-env's nonlinear vehicle (``lanekeep crosscheck``).

Every controller runs on the same seeded episodes of ``lanekeep/LaneKeep-v0`` (the linear
model) and ``lanekeep/LaneKeepHighway-v0`` (the Table 1 car as highway-env's nonlinear
``BicycleVehicle``, :mod:`lanekeep_env.highway`): episode ``i`` is ``reset(seed=seed + i)``
on both, which draws the same speed, adhesion and its steps, actuator bandwidth, road and
(for as long as the linear car in the highway env's internal LaneKeep-v0 stays within 5 m
of its lane) the same measurement noise. The closed loop and the per-episode metrics are
those of :mod:`studies.evaluate` (:func:`~studies.evaluate.rollout`,
:func:`~studies.evaluate.episode_metrics`), with each controller's declared sensor
geometry.

Paired metrics (per controller; ``lin`` the linear env, ``hw`` highway-env, ``diff`` =
``hw - lin`` per episode, then averaged):

``peak_dy_m``, ``rms_dy_m`` [m]
    Peak and RMS |dy_S| (at the controller's sensor S).
``peak_ay`` [m/s^2]
    Peak |ay_S|.
``departures``
    Number of episodes that ended at a lane departure.
``pass_rate``
    Fraction of episodes with peak |dy_S| within the scenario's limit
    (``Scenario.pass_limit_m``, 0.15 m nominal) and no departure.

The worst episode (largest peak |dy_S| on either simulator) is re-run on both and
overlaid (:func:`studies.evaluate_plots.episode_plot`).

Where the linear model stops holding (:func:`linearity_sweep`): the vehicle models alone
(no road, no sensors), the nonlinear one (:func:`lanekeep_env.highway.vehicle.command_response`)
and the linear one (eq. 1 with the actuator, :func:`lanekeep_env.plant.lateral_plant_ss`
sampled with the commands held, ZOH), driven by the same steering commands, at
v = 10, 20, 40 m/s: (a) a steering step of amplitude ``delta``; (b) the steering sequence
with which the controller (default ``lqg``) takes a curvature step of ``k x 0.2 g / v^2``
in the linear env (noise off, angle limit 0.6 rad, no rate limit). The deviation is
``max_t |x_hw - x_lin| / max_t |x_lin|`` for ``x = r`` and ``ay_S``, the larger of the
two; the limit is the smallest amplitude at which it exceeds 5 % (log-interpolated
between grid points; None if never on the grid).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lanekeep_env.controller import Controller
from lanekeep_env.highway import DEFAULT_SIM_HZ, LaneKeepHighwayEnv, check_supported
from lanekeep_env.road import rho_max
from lanekeep_env.scenarios import Scenario, get_scenario
from lanekeep_env.serialize import jsonify
from studies.evaluate import (
    EpisodeMetrics,
    Trajectory,
    episode_metrics,
    make_env,
    rollout,
)

__all__ = [
    "PAIRED_METRICS",
    "CrosscheckResult",
    "LinearitySweep",
    "crosscheck",
    "crosscheck_figures",
    "crosscheck_markdown",
    "linearity_sweep",
    "sweep_plot",
    "write_crosscheck",
]

#: Paired real-valued metrics, with units.
PAIRED_METRICS: dict[str, str] = {"peak_dy_m": "m", "rms_dy_m": "m", "peak_ay": "m/s^2"}
#: Speeds of the linearity sweep [m/s].
SWEEP_SPEEDS = (10.0, 20.0, 40.0)
#: Curvature-step amplitudes of the sweep, multiples of 0.2 g / v^2 (eq. 10).
SWEEP_CURVE_SCALES = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
#: Steering-step amplitudes of the sweep [deg].
SWEEP_STEER_DEG = (0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0)
#: Deviation at which the linear model no longer holds.
SWEEP_THRESHOLD = 0.05


# --------------------------------------------------------------------------- paired runs
@dataclass
class CrosscheckResult:
    """Paired metrics of every controller on both simulators.

    Attributes
    ----------
    scenario : Scenario
    seed, episodes : int
        Episode ``i`` used ``reset(seed=seed + i)`` on both simulators.
    sim_hz : float
        Simulation frequency of the highway-env plant [Hz].
    dy_limit_m : float
        Pass threshold on peak |dy_S| [m].
    controllers : list of str
    per_episode : dict name -> {"linear": [EpisodeMetrics], "highway": [EpisodeMetrics]}
    summary : dict name -> dict
        Per metric of :data:`PAIRED_METRICS`: ``linear``, ``highway`` (means), ``diff``
        (mean of ``hw - lin``), ``max_abs_diff``; ``departures`` and ``pass_rate`` per
        simulator; ``worst_episode``.
    draws : list of dict
        The drawn episodes.
    worst : dict name -> {"linear": Trajectory, "highway": Trajectory}
        The worst episode's trajectories (not serialized).
    sweep : LinearitySweep or None
    """

    scenario: Scenario
    seed: int
    episodes: int
    sim_hz: float
    dy_limit_m: float
    controllers: list[str]
    per_episode: dict[str, dict[str, list[EpisodeMetrics]]]
    summary: dict[str, dict[str, Any]]
    draws: list[dict[str, Any]] = field(default_factory=list)
    worst: dict[str, dict[str, Trajectory]] = field(default_factory=dict, repr=False)
    sweep: LinearitySweep | None = None

    def to_json(self) -> dict[str, Any]:
        """A JSON-serializable dict (NaN/inf as null)."""
        return jsonify(
            {
                "scenario": self.scenario.to_dict(),
                "seed": self.seed,
                "episodes": self.episodes,
                "sim_hz": self.sim_hz,
                "dy_limit_m": self.dy_limit_m,
                "metric_units": PAIRED_METRICS,
                "controllers": self.controllers,
                "summary": self.summary,
                "per_episode": {
                    n: {k: [asdict(m) for m in ms] for k, ms in d.items()}
                    for n, d in self.per_episode.items()
                },
                "draws": self.draws,
                "sweep": None if self.sweep is None else self.sweep.to_json(),
            }
        )


def _summary(lin: list[EpisodeMetrics], hw: list[EpisodeMetrics]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in PAIRED_METRICS:
        a = np.array([getattr(m, k) for m in lin])
        b = np.array([getattr(m, k) for m in hw])
        out[k] = {
            "linear": float(a.mean()),
            "highway": float(b.mean()),
            "diff": float((b - a).mean()),
            "max_abs_diff": float(np.abs(b - a).max()),
        }
    out["departures"] = {"linear": sum(m.failed for m in lin), "highway": sum(m.failed for m in hw)}
    out["pass_rate"] = {
        "linear": float(np.mean([m.passed for m in lin])),
        "highway": float(np.mean([m.passed for m in hw])),
    }
    peaks = [max(a.peak_dy_m, b.peak_dy_m) for a, b in zip(lin, hw, strict=True)]
    out["worst_episode"] = int(np.argmax(peaks))
    return out


def check_crosscheck(controllers: Sequence[Controller], scenario: str, **overrides: Any):
    """The scenario (with ``overrides``) the cross-check of ``controllers`` would run;
    ``ValueError`` if it is outside LaneKeepHighway-v0's support for any controller's
    geometry, or if ``overrides`` set the geometry. Nothing is run."""
    from studies.resolve import controller_geometry

    bad = sorted({"d_s", "d_t"} & set(overrides))
    if bad:
        raise ValueError(f"overrides: {bad} are set per controller from its declared geometry")
    sc = get_scenario(scenario, **overrides)
    for c in controllers:
        g = controller_geometry(c)
        try:
            check_supported(sc.replace(d_s=g.d_s, d_t=g.d_t))
        except ValueError as exc:
            raise ValueError(f"scenario {sc.name!r} with controller {c.name}: {exc}") from None
    return sc


def crosscheck(
    controllers: Sequence[Controller | str],
    scenario: str | Scenario | Mapping[str, Any] = "nominal",
    episodes: int = 20,
    seed: int = 0,
    *,
    sim_hz: float = DEFAULT_SIM_HZ,
    progress: bool = True,
    **overrides: Any,
) -> CrosscheckResult:
    """Run every controller on the same seeded episodes of both simulators.

    Parameters
    ----------
    controllers : sequence of Controller or str
        Controllers or specs of :func:`studies.resolve.resolve_controller` (registry names,
        run directories); names must be unique.
    scenario : str, Scenario or dict
        LaneKeep-v0 scenario; it must be within LaneKeepHighway-v0's support
        (:func:`lanekeep_env.highway.check_supported`) for every controller's geometry.
    episodes : int
        Number of episodes, >= 1.
    seed : int
        Seed of episode 0, >= 0.
    sim_hz : float
        Simulation frequency of the highway-env plant [Hz].
    progress : bool
        Show a tqdm bar over episodes x controllers.
    **overrides
        Scenario fields (not ``d_s`` / ``d_t``: set per controller).

    Raises
    ------
    ValueError
        Unknown controller or scenario, a scenario outside highway-env's support,
        ``episodes < 1`` or ``seed < 0``.
    """
    from tqdm.auto import tqdm

    from studies.evaluate import _check_int, _draw_record, _resolve
    from studies.resolve import controller_geometry

    episodes = _check_int("episodes", episodes, 1)
    seed = _check_int("seed", seed, 0)
    ctrls = _resolve(controllers)
    sc = check_crosscheck(ctrls, scenario, **overrides)  # all checks before any run
    geoms = [controller_geometry(c) for c in ctrls]
    limit = sc.pass_limit_m
    pairs = [
        (make_env(sc, g), LaneKeepHighwayEnv(sc, sim_hz=sim_hz, d_s=g.d_s, d_t=g.d_t))
        for g in geoms
    ]
    per = {c.name: {"linear": [], "highway": []} for c in ctrls}
    draws: list[dict[str, Any]] = []
    bar = tqdm(total=episodes * len(ctrls), desc="crosscheck", unit="ep", disable=not progress)
    try:
        for i in range(episodes):
            for c, (lin_env, hw_env) in zip(ctrls, pairs, strict=True):
                a = rollout(c, lin_env, seed + i)
                b = rollout(c, hw_env, seed + i)
                if a.episode != b.episode:  # pairing broken
                    raise RuntimeError(f"episode {i}: the simulators drew {a.episode}, {b.episode}")
                per[c.name]["linear"].append(episode_metrics(a, seed + i, limit))
                per[c.name]["highway"].append(episode_metrics(b, seed + i, limit))
                bar.update(1)
            draws.append(_draw_record(a.episode))
        summary = {n: _summary(d["linear"], d["highway"]) for n, d in per.items()}
        worst = {}
        for c, (lin_env, hw_env) in zip(ctrls, pairs, strict=True):
            k = seed + summary[c.name]["worst_episode"]
            worst[c.name] = {"linear": rollout(c, lin_env, k), "highway-env": rollout(c, hw_env, k)}
    finally:
        bar.close()
        for lin_env, hw_env in pairs:
            lin_env.close()
            hw_env.close()
    return CrosscheckResult(
        sc,
        seed,
        episodes,
        pairs[0][1].sim_hz,
        limit,
        [c.name for c in ctrls],
        per,
        summary,
        draws,
        worst,
    )


# --------------------------------------------------------------------------- sweep
@dataclass
class LinearitySweep:
    """Deviation of the nonlinear from the linear vehicle over amplitude and speed.

    Attributes
    ----------
    speeds : tuple of float
        [m/s].
    curve_scales : tuple of float
        Curvature-step amplitudes, multiples of 0.2 g / v^2.
    steer_deg : tuple of float
        Steering-step amplitudes [deg].
    curve_dev, steer_dev : dict speed -> list of float
        Deviation (module docstring) at each amplitude.
    curve_limit, steer_limit : dict speed -> float or None
        Amplitude where the deviation first exceeds ``threshold`` (curvature in multiples
        of 0.2 g / v^2, steering in deg).
    threshold : float
    controller : str
        The controller whose commands drive the curvature sweep.
    mu : float
    """

    speeds: tuple[float, ...]
    curve_scales: tuple[float, ...]
    steer_deg: tuple[float, ...]
    curve_dev: dict[float, list[float]]
    steer_dev: dict[float, list[float]]
    curve_limit: dict[float, float | None]
    steer_limit: dict[float, float | None]
    threshold: float
    controller: str
    mu: float

    def to_json(self) -> dict[str, Any]:
        return jsonify(
            {
                k: ({str(a): b for a, b in v.items()} if isinstance(v, dict) else v)
                for k, v in asdict(self).items()
            }
        )


def _limit(amps: Sequence[float], dev: Sequence[float], threshold: float) -> float | None:
    """First crossing of ``threshold`` by ``dev`` over ``amps``, log-interpolated."""
    for j, d in enumerate(dev):
        if d > threshold:
            if j == 0:
                return float(amps[0])
            a0, a1, d0 = math.log(amps[j - 1]), math.log(amps[j]), dev[j - 1]
            return float(math.exp(a0 + (a1 - a0) * (threshold - d0) / (d - d0)))
    return None


def _deviation(
    commands: np.ndarray, v: float, mu: float, bw: float, dt: float, d_s: float, sim_hz: float
) -> float:
    import control as ct

    from lanekeep_env.highway.vehicle import command_response
    from lanekeep_env.params import ActuatorParams, SensorGeometry
    from lanekeep_env.plant import lateral_plant_ss

    r_hw, ay_hw = command_response(
        commands, v, mu, bandwidth_hz=bw, dt=dt, substeps=round(sim_hz * dt), d_s=d_s
    )
    P = lateral_plant_ss(v, mu, geometry=SensorGeometry(d_s=d_s), actuator=ActuatorParams(bw))
    Pd = ct.sample_system(P[["r", "ay_S"], "delta"], dt, method="zoh")
    u = np.append(commands, commands[-1])
    y = ct.forced_response(Pd, np.arange(u.size) * dt, u).outputs
    dev = 0.0
    for lin, hw in ((y[0], r_hw), (y[1], ay_hw)):
        dev = max(dev, float(np.max(np.abs(hw - lin)) / np.max(np.abs(lin))))
    return dev


def _curve_commands(
    controller: Controller, v: float, scale: float, mu: float, bw: float, steps: int
) -> np.ndarray:
    """The controller's commands [rad] in the linear env for a curvature step of ``scale``
    x 0.2 g / v^2 at t = 1 s (noise off, angle limit 0.6 rad, no rate limit)."""
    import gymnasium as gym

    from studies.resolve import controller_geometry

    g = controller_geometry(controller)
    sc = get_scenario(
        "nominal",
        v_range=(v, v),
        mu_range=(mu, mu),
        bandwidth_hz_range=(bw, bw),
        event_time_range=(1.0, 1.0),
        episode_steps=steps,
        delta_max=0.6,
        delta_rate_max=math.inf,
        noise_dy_S=0.0,
        noise_dy_T=0.0,
        noise_r=0.0,
        noise_v=0.0,
        noise_rho_ref=0.0,
        lane_margin=5.0,
    )
    env = make_env(sc, g)
    rho = rho_max(v, scale)  # the nominal curvature step, scale * 0.2 g / v^2

    class _Fixed(gym.Wrapper):
        def reset(self, *, seed=None, options=None):
            return self.env.reset(seed=seed, options={"rho_events": ((50, rho),)})

    try:
        return rollout(controller, _Fixed(env), 0).command
    finally:
        env.close()


def linearity_sweep(
    controller: Controller | str = "lqg",
    *,
    speeds: Sequence[float] = SWEEP_SPEEDS,
    curve_scales: Sequence[float] = SWEEP_CURVE_SCALES,
    steer_deg: Sequence[float] = SWEEP_STEER_DEG,
    mu: float = 1.0,
    bandwidth_hz: float = 10.0,
    threshold: float = SWEEP_THRESHOLD,
    sim_hz: float = DEFAULT_SIM_HZ,
    duration: float = 4.0,
    progress: bool = False,
) -> LinearitySweep:
    """Where the nonlinear vehicle departs from the linear one (module docstring).

    Parameters
    ----------
    controller : Controller or str
        Drives the curvature sweep (its commands in the linear env).
    speeds : sequence of float
        [m/s].
    curve_scales : sequence of float
        Curvature-step amplitudes, increasing, multiples of 0.2 g / v^2.
    steer_deg : sequence of float
        Steering-step amplitudes, increasing [deg].
    mu, bandwidth_hz : float
        Adhesion and actuator bandwidth [Hz].
    threshold : float
        Deviation defining the limit, in (0, 1).
    sim_hz : float
        Simulation frequency of the nonlinear vehicle [Hz].
    duration : float
        Length of each run [s].
    """
    from tqdm.auto import tqdm

    from studies.resolve import resolve_controller

    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must lie in (0, 1), got {threshold!r}")
    for name, amps in (("curve_scales", curve_scales), ("steer_deg", steer_deg)):
        if not amps or any(a <= 0 for a in amps) or list(amps) != sorted(amps):
            raise ValueError(f"{name} must be increasing positive amplitudes, got {amps!r}")
    ctrl = resolve_controller(controller) if isinstance(controller, str) else controller
    dt = 0.02
    steps = round(duration / dt)
    d_s = 1.96
    curve_dev: dict[float, list[float]] = {}
    steer_dev: dict[float, list[float]] = {}
    total = len(speeds) * (len(curve_scales) + len(steer_deg))
    with tqdm(total=total, desc="sweep", unit="run", disable=not progress) as bar:
        for v in speeds:
            v = float(v)
            curve_dev[v], steer_dev[v] = [], []
            for k in curve_scales:
                cmd = _curve_commands(ctrl, v, float(k), mu, bandwidth_hz, steps)
                curve_dev[v].append(_deviation(cmd, v, mu, bandwidth_hz, dt, d_s, sim_hz))
                bar.update(1)
            for a in steer_deg:
                cmd = np.full(steps, math.radians(a))
                steer_dev[v].append(_deviation(cmd, v, mu, bandwidth_hz, dt, d_s, sim_hz))
                bar.update(1)
    return LinearitySweep(
        tuple(map(float, speeds)),
        tuple(map(float, curve_scales)),
        tuple(map(float, steer_deg)),
        curve_dev,
        steer_dev,
        {v: _limit(curve_scales, d, threshold) for v, d in curve_dev.items()},
        {v: _limit(steer_deg, d, threshold) for v, d in steer_dev.items()},
        float(threshold),
        ctrl.name,
        float(mu),
    )


def sweep_plot(sweep: LinearitySweep):
    """Deviation over amplitude, one line per speed, for both sweeps; returns (fig, axes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2))
    for v in sweep.speeds:
        axes[0].loglog(sweep.curve_scales, sweep.curve_dev[v], "o-", label=f"v = {v:g} m/s")
        axes[1].loglog(sweep.steer_deg, sweep.steer_dev[v], "o-", label=f"v = {v:g} m/s")
    for ax in axes:
        ax.axhline(sweep.threshold, color="k", ls="--", lw=0.8, label=f"{sweep.threshold:.0%}")
        ax.set_ylabel("max |x_hw - x_lin| / max |x_lin|, x = r, a_y,S")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_xlabel("curvature step [× 0.2 g / v²]")
    axes[0].set_title(
        f"{sweep.controller}'s steering for a curvature step, µ = {sweep.mu:g}", fontsize=9
    )
    axes[1].set_xlabel("steering step δ [deg]")
    axes[1].set_title(f"steering step through the actuator, µ = {sweep.mu:g}", fontsize=9)
    fig.tight_layout()
    return fig, axes


# --------------------------------------------------------------------------- report
def _f(x: Any, fmt: str = ".4f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return format(x, fmt)


def crosscheck_markdown(
    res: CrosscheckResult, figures: Mapping[str, str] | None = None, level: int = 2
) -> list[str]:
    """The cross-check section (a heading of ``level``), lines of Markdown."""
    h = "#" * level
    sc = res.scenario
    L = [
        f"{h} Cross-check on highway-env's nonlinear vehicle",
        "",
        f"{res.episodes} '{sc.name}' episodes (seeds {res.seed}..{res.seed + res.episodes - 1}), "
        "the same draws on `lanekeep/LaneKeep-v0` (linear) and `lanekeep/LaneKeepHighway-v0` "
        f"(highway-env `BicycleVehicle` with Table 1, Euler at {res.sim_hz:g} Hz). "
        f"diff = highway-env − linear, per episode; pass: peak |Δy_S| ≤ {res.dy_limit_m:g} m "
        "and no lane departure.",
        "",
        "| controller | metric | linear | highway-env | mean diff | max abs diff |",
        "|---|---|---|---|---|---|",
    ]
    for name in res.controllers:
        s = res.summary[name]
        for k, unit in PAIRED_METRICS.items():
            m = s[k]
            L.append(
                f"| {name} | mean {k} [{unit}] | {_f(m['linear'])} | {_f(m['highway'])} | "
                f"{_f(m['diff'], '+.4f')} | {_f(m['max_abs_diff'])} |"
            )
        d, p = s["departures"], s["pass_rate"]
        L.append(
            f"| {name} | lane departures | {d['linear']} | {d['highway']} | "
            f"{d['highway'] - d['linear']:+d} | |"
        )
        L.append(
            f"| {name} | pass rate | {p['linear']:.0%} | {p['highway']:.0%} | "
            f"{p['highway'] - p['linear']:+.0%} | |"
        )
    L.append("")
    if res.sweep is not None:
        sw = res.sweep
        L += [
            f"{h}# Where the linear model stops holding",
            "",
            f"Deviation of the nonlinear vehicle from eq. (1) under the same commands "
            f"(µ = {sw.mu:g}; > {sw.threshold:.0%} marks the limit; the curvature sweep "
            f"drives both with `{sw.controller}`'s steering for the step in the linear env).",
            "",
            "| v [m/s] | curvature-step limit [× 0.2 g/v²] | steering-step limit [deg] |",
            "|---|---|---|",
        ]
        for v in sw.speeds:
            L.append(f"| {v:g} | {_f(sw.curve_limit[v], '.3g')} | {_f(sw.steer_limit[v], '.3g')} |")
        L.append("")
    for caption, fname in (figures or {}).items():
        L += [f"{h}# {caption}", "", f"![{caption}]({fname})", ""]
    return L


def crosscheck_figures(res: CrosscheckResult) -> dict[str, tuple[str, Any]]:
    """The figures: caption -> (file name, (fig, axes)); the worst episode of each
    controller on both simulators overlaid, and the linearity sweep if present."""
    from studies.evaluate_plots import episode_plot

    figs: dict[str, tuple[str, Any]] = {}
    for j, name in enumerate(res.controllers):
        k = res.seed + res.summary[name]["worst_episode"]
        fig = episode_plot(
            res.worst[name],
            title=f"{name}: episode seed {k}",
            dy_limit_m=res.dy_limit_m,
            delta_max=res.scenario.delta_max,
        )
        figs[f"{name}: worst episode (seed {k}), linear vs highway-env"] = (
            f"crosscheck_worst_{j}.png",
            fig,
        )
    if res.sweep is not None:
        figs["Linearity sweep: deviation of the nonlinear vehicle over amplitude"] = (
            "linearity_sweep.png",
            sweep_plot(res.sweep),
        )
    return figs


def write_crosscheck(res: CrosscheckResult, out_dir: str | Path) -> Path:
    """Write ``report.md``, ``crosscheck.json`` and the figures into the new ``out_dir``
    (all or nothing: :func:`studies.output.new_output_dir`)."""
    import json

    import matplotlib.pyplot as plt

    from studies.output import new_output_dir

    with new_output_dir(out_dir) as tmp:
        captions = {}
        for caption, (fname, (fig, _)) in crosscheck_figures(res).items():
            fig.savefig(tmp / fname, dpi=100)
            plt.close(fig)
            captions[caption] = fname
        md = ["# lanekeep cross-check", "", *crosscheck_markdown(res, captions)]
        (tmp / "report.md").write_text("\n".join(md) + "\n")
        (tmp / "crosscheck.json").write_text(json.dumps(res.to_json(), indent=1) + "\n")
    return Path(out_dir)
