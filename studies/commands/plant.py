"""``lanekeep plant``: the vehicle analysis at one operating point."""

from __future__ import annotations

import argparse
import json

HELP = "analyse the car at one operating point (poles, zeros, damping, gains, d_S0, phase)"
DESCRIPTION = (
    "Print the single-track model analysis at speed v, adhesion mu and look-ahead d_S: "
    "pole pair (omega_p, D_p), zeros and damping of V_CG and V_S, V(0), V(inf), d_S0 "
    "(eq. 23) and the extremes of the unwrapped phase of V_S over 0.1-2 Hz. Frequencies "
    "in rad/s."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--v", type=float, default=40.0, help="speed v [m/s] in [1, 150] (default 40)")
    p.add_argument("--mu", type=float, default=1.0, help="road adhesion in [0.05, 1] (default 1)")
    p.add_argument(
        "--d-s",
        dest="d_s",
        type=float,
        default=1.96,
        help="look-ahead d_S of the sensor ahead of the CG [m] (default 1.96, front bumper)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")


def _fmt_c(z: complex) -> str:
    return f"{z.real:+.4f}{z.imag:+.4f}j"


def run(args: argparse.Namespace) -> int:
    from lanekeep_env.analysis import analyse_plant

    a = analyse_plant(args.v, args.mu, args.d_s)
    if args.json:
        print(json.dumps(a.to_json()))
        return 0
    print(f"Operating point: v = {a.v:g} m/s, mu = {a.mu:g}, d_S = {a.d_s:g} m")
    print(f"  poles of D(s):        {', '.join(_fmt_c(z) for z in a.poles)} rad/s")
    print(f"  pole pair:            omega_p = {a.omega_p:.4f} rad/s, D_p = {a.D_p:.4f}")
    print(f"  zeros of V_CG:        {', '.join(_fmt_c(z) for z in a.zeros_V_CG)} rad/s")
    print(f"                        omega_z = {a.omega_z_V_CG:.4f} rad/s, D_z = {a.D_z_V_CG:.4f}")
    print(f"  zeros of V_S:         {', '.join(_fmt_c(z) for z in a.zeros_V_S)} rad/s")
    print(f"                        omega_z = {a.omega_z_V_S:.4f} rad/s, D_z = {a.D_z_V_S:.4f}")
    print(f"  V_CG(0), V_CG(inf):   {a.V_CG_0:.4f}, {a.V_CG_inf:.4f} m/s^2/rad")
    print(f"  V_S(0),  V_S(inf):    {a.V_S_0:.4f}, {a.V_S_inf:.4f} m/s^2/rad")
    print(f"  d_S0 (eq. 23):        {a.d_S0:.4f} m")
    print(
        f"  phase of V_S, 0.1-2 Hz: max lag {a.max_phase_lag_V_S_deg:.2f} deg, "
        f"max lead {a.max_phase_lead_V_S_deg:.2f} deg"
    )
    return 0
