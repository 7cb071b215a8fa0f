"""``lanekeep linearize``: a learned policy's LTI controller at the lane centre, as JSON."""

from __future__ import annotations

import argparse
import json
import math
import os
import secrets
from pathlib import Path

HELP = "linearize a trained policy at the lane centre and write its LTI controller as JSON"
DESCRIPTION = (
    "Linearize the deployed path of a trained policy (VecNormalize -> deterministic actor -> "
    "action clip) at the lane centre on a straight road with zero history at speed v: "
    "trim (the policy's output there) and the steady offset it causes, the Jacobian by "
    "autograd checked against central finite differences, and the discrete LTI controller "
    "(inputs the raw signals except v, output delta [rad], dt of the env). --out writes A, "
    "B, C, D, dt, names, operating point, trim and the Jacobian check as JSON (rebuild with "
    "control.ss(A, B, C, D, dt)). --validity adds the comparison of the policy and its "
    "linearization in closed loop for curvature steps of growing amplitude. The JSON's "
    "'loop' is the SISO loop L of the audit at the plant point (v, --mu, --actuator-hz), "
    "broken at the steering command and sampled as it runs, with its w-plane form for "
    "control.stability_margins (see studies/loop_export.py). --at equilibrium linearizes at "
    "the policy's own settled equilibrium on a straight road instead of zero history; both "
    "report the Jacobian difference between the two points. --validity then separates the "
    "policy's own nonlinearity (open loop, on its recorded observations) from the loop's "
    "amplification (max|S|, max|T|) and names the case (agents/validity.py)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run directory (from lanekeep train)")
    p.add_argument("--v", type=float, default=40.0, help="speed v [m/s] in [1, 150] (default 40)")
    p.add_argument(
        "--mu",
        type=float,
        default=1.0,
        help="road adhesion in [0.05, 1] of the plant point: trim offset, validity and the "
        "exported loop (default 1)",
    )
    p.add_argument(
        "--actuator-hz",
        "--bandwidth-hz",
        dest="bandwidth_hz",
        metavar="HZ",
        type=float,
        default=10.0,
        help="actuator -3 dB bandwidth [Hz] in [1, 50] of the plant point: trim offset, validity "
        "and the exported loop (default 10; --bandwidth-hz is the same option)",
    )
    p.add_argument(
        "--at",
        choices=("zero", "equilibrium"),
        default="zero",
        help="operating point: zero history at the lane centre (default, the audit's) or the "
        "policy's settled straight-road equilibrium",
    )
    p.add_argument(
        "--which",
        choices=("best", "final"),
        default="best",
        help="model of the run: best by evaluation (default) or final",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="write the linearization (with 'loop') as JSON here"
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument(
        "--validity",
        action="store_true",
        help="also compare policy and linearization in closed loop (a few seconds)",
    )
    p.add_argument("--json", action="store_true", help="print the JSON instead of text")


def _write_atomic(path: Path, text: str) -> None:
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise FileNotFoundError(f"--out: directory {path.parent} does not exist")
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _g(x: float, fmt: str = ".4g") -> str:
    return "inf" if math.isinf(x) else ("nan" if math.isnan(x) else format(x, fmt))


def _loop(lin, args: argparse.Namespace) -> dict:
    """The audit's loop L of the linearized controller at (v, mu, actuator) (JSON-ready)."""
    from lanekeep_env.controller import LTIController
    from lanekeep_env.params import SensorGeometry
    from studies.loop_export import loop_json

    K = lin.controller
    c = LTIController(str(args.run), tuple(K.input_labels), lambda v: K)
    geometry = SensorGeometry(d_s=lin.d_s, d_t=lin.d_t)
    return loop_json(c, lin.v, args.mu, args.bandwidth_hz, K=K, geometry=geometry)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from agents.linearize import linearize
    from agents.policy import load_deployed
    from lanekeep_env.params import check_actuator_hz, check_mu, check_v

    check_v(args.v)
    check_mu(args.mu)
    check_actuator_hz(args.bandwidth_hz, "--actuator-hz (actuator bandwidth [Hz])")
    if args.out is not None:
        from studies.output import check_writable

        check_writable(args.out)
    if (
        args.out is not None
        and Path(args.out).exists()
        and not (args.force and Path(args.out).is_file())
    ):
        what = "is a directory" if Path(args.out).is_dir() else "exists (--force overwrites it)"
        raise ValueError(f"--out: {args.out} {what}")
    policy = load_deployed(Path(args.run), args.which)
    lin = linearize(
        policy,
        args.v,
        at=args.at,
        mu=args.mu,
        bandwidth_hz=args.bandwidth_hz,
        source=str(args.run),
    )
    study = None
    if args.validity:
        from agents.validity import validity_study

        study = validity_study(policy, lin, mu=args.mu, bandwidth_hz=args.bandwidth_hz)
        lin.extra["validity"] = study.to_json()
    data = lin.to_json()
    data["loop"] = _loop(lin, args)
    text = json.dumps(data, indent=2, allow_nan=False)
    if args.out is not None:
        _write_atomic(args.out, text + "\n")
    if args.json:
        print(text)
        return 0
    K, o, c = lin.controller, lin.offset, lin.jacobian_check
    print(f"Linearization of {args.run} ({lin.algo.upper()}) at v = {lin.v:g} m/s")
    inside = "inside" if lin.v_in_training_range else "OUTSIDE"
    print(f"  training speeds:      {lin.v_range[0]:g}-{lin.v_range[1]:g} m/s ({inside})")
    if lin.at == "equilibrium":
        print(
            f"  operating point:      the policy's equilibrium, dy_CG = {lin.point_dy:+.5f} m "
            f"(settled after {lin.settle_time_s:.3g} s on a straight road)"
        )
    else:
        print("  operating point:      zero history at the lane centre")
    print(
        "  J_eq vs J_zero:       ||J_eq - J_zero||/||J_zero|| = "
        f"{_g(lin.jacobian_difference, '.3g')} "
        f"(equilibrium dy = {_g(lin.equilibrium_dy, '+.5f')} m)"
    )
    print(
        f"  trim:                 action {lin.trim_action:+.5f}, delta* = {lin.trim:+.6f} rad"
        f" ({math.degrees(lin.trim):+.4f} deg)"
    )
    if o.integral_action:
        print("  trim offset:          0 (integral action)")
    else:
        print(
            f"  trim offset:          dy_S = {_g(o.offset_dy_S, '+.5f')} m "
            f"(formula {_g(o.offset_formula, '+.5f')} m; closed loop "
            f"{'stable' if o.stable else 'UNSTABLE'} at mu = {o.mu:g}, {o.bandwidth_hz:g} Hz)"
        )
    print(f"  policy equilibrium:   dy_S = {_g(o.offset_policy, '+.5f')} m (nonlinear, a = 0)")
    print(
        f"  saturation at o*:     action clip {'ACTIVE' if lin.action_clip_active else 'inactive'}"
        f"; VecNormalize clip {', '.join(lin.obs_clip_active) or 'inactive'}"
    )
    steps = ", ".join(f"h={h:g}: {_g(r, '.2e')}" for h, r in zip(c.steps, c.rel_error, strict=True))
    print(f"  Jacobian vs FD:       ||J_fd - J||/||J|| {steps}")
    print(f"  LTI controller:       {K.nstates} states, inputs {list(K.input_labels)}, dt = {K.dt}")
    dc = np.real(np.ravel(K(1.0)))
    print(
        "  DC gains K(z=1):      "
        + ", ".join(f"{k} {x:+.4g}" for k, x in zip(K.input_labels, dc, strict=True))
    )
    print(f"  d delta / d v:        {lin.scheduling_gain:+.4g} rad/(m/s) (scheduling, not in LTI)")
    lp = data["loop"]
    print(
        f"  loop L (audit):       {len(lp['A'])} states, dt = {lp['dt']:g} s, at v = {lp['v']:g}"
        f" m/s, mu = {lp['mu']:g}, {lp['actuator_hz']:g} Hz (JSON 'loop', with 'w_plane')"
    )
    if study is not None:
        print("  validity (policy vs linear closed loop, curvature steps x 0.2 g/v^2):")
        for s in study.comparisons:
            flags = [
                n
                for n, f in (
                    ("angle limit", s.angle_limit_active),
                    ("rate limit", s.rate_limit_active),
                    ("left 5 m", s.terminated),
                )
                if f
            ]
            print(
                f"    {s.fraction:8.4g} x: dev dy_S {_g(s.deviation_dy_S, '.3%')}, "
                f"delta {_g(s.deviation_delta, '.3%')}; "
                f"open loop {_g(s.open_loop_deviation, '.3%')}"
                + (f" [{', '.join(flags)}]" if flags else "")
            )
        a = study.amplification
        print(
            f"    loop amplification: max|S| {a.max_S:.3g} at {a.omega_S:.3g} rad/s, max|T| "
            f"{a.max_T:.3g} at {a.omega_T:.3g} rad/s; X = {_g(a.step_change, '.3g')} "
            f"(step), {_g(a.H_change, '.3g')} (|H|); case: {study.case}"
        )
        sp = study.spread
        print(
            f"    Jacobian over a ball of {sp.radius:g} obs units: max ||J-J*||/||J*|| "
            f"{sp.max_rel_deviation:.3g}, max ||J|| {sp.lipschitz_estimate:.4g} "
            f"(global bound {_g(sp.lipschitz_bound)})"
        )
        print(f"    {study.verdict()}")
    if args.out is not None:
        print(f"  written:              {args.out}")
    return 0
