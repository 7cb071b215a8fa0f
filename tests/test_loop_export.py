"""The audit's loop L exported for python-control users (studies/loop_export.py, the
``loop`` of ``lanekeep linearize --out`` and ``loops.json`` of ``lanekeep audit --out``).

The margin checks read the JSON with ``json`` and rebuild the loop with ``control.ss``
only (:func:`_margins_python_control`), as a user would, and compare with the audit.

Tolerances
----------
Gain margins [dB] and phase margins [deg]: 1e-3 absolute. For a discrete loop the audit
finds crossings on python-control's smoothing spline through its 600-point log grid (2.3 %
spacing); the w-plane form's crossings are exact roots of the polynomial method. Measured
over the 7 classical designs and W_4's policy at the 84 default grid points each: at most
3.6e-5 apart. 1e-3 leaves a factor ~30 for the spline's interpolation error; a wrong loop,
a spurious crossing or the z polynomial method's misplaced crossings (>= 5e-3 dB, usually
whole dB) fail it.
Crossover frequencies: 1e-5 relative (same reason; observed at most 3e-7). Disk margin
alpha: 1e-4 relative: both values are minima over finite grids (the audit's refined to
0.2 % spacing around its minimum, here 20 000 log-spaced points); observed at most 5e-6.
"""

from __future__ import annotations

import json
import math

import control as ct
import numpy as np
import pytest
from known_policies import reference_policy, save_run

from classical.registry import get_controller
from studies.audit import AuditSettings, audit_point, closed_loop_at
from studies.cli import main
from studies.loop_export import (
    FORMAT,
    SIGN_CONVENTION,
    grid_loops_json,
    loop_from_json,
    loop_json,
    to_w_plane,
)
from studies.resolve import controller_geometry, resolve_controller

#: on one xdist worker with the other tests that build the gain-scheduled designs (vla1-3,
#: zeromod): their schedules are tuned once per process (classical.designs.schedule), ~5 s each
pytestmark = pytest.mark.xdist_group("gain_schedules")

#: The audit's AuditSettings.epsw [rad/s]: crossings below it (the double integrator's at
#: omega -> 0) are not margins.
EPSW = 1e-4
TOL_DB_DEG = 1e-3
TOL_OMEGA_REL = 1e-5
TOL_ALPHA_REL = 1e-4

#: An exactly linear learned policy with 4 controller inputs: PD on dy_S (history 1) plus
#: small dy_T and yaw-rate feedback and curvature feedforward, in observation units; weights
#: exactly representable in float32. Stable at v = 40 m/s (measured: GM 24 dB, PM 22-39 deg).
W_4 = {
    "dy_S[k]": -0.5078125,
    "dy_S[k-1]": 0.5,
    "dy_T[k]": -0.00390625,
    "r[k]": -0.0625,
    "rho_ref[k]": 0.09375,
}
ENV_4 = {"observe": ["dy_S", "dy_T", "r", "v", "rho_ref"], "history": 1, "command_history": 1}


def _margins_python_control(d: dict) -> dict[str, float]:
    """Margins of one loop dict with json data and python-control alone (the user recipe)."""
    dt = d["dt"]
    w = d["w_plane"]
    Lw = ct.ss(w["A"], w["B"], w["C"], w["D"])
    gm, pm, _sm, nu_pc, nu_gc, _ = (
        np.atleast_1d(np.asarray(x, dtype=float)) for x in ct.stability_margins(Lw, returnall=True)
    )
    wpc = (2 / dt) * np.arctan(nu_pc * dt / 2)  # back from the w-plane's frequency
    wgc = (2 / dt) * np.arctan(nu_gc * dt / 2)
    gm, wpc = gm[wpc > EPSW], wpc[wpc > EPSW]
    pm, wgc = pm[wgc > EPSW], wgc[wgc > EPSW]
    up, lo = gm > 1, gm < 1
    i = int(np.argmin(np.abs(pm))) if len(pm) else None
    L = ct.ss(d["A"], d["B"], d["C"], d["D"], dt)
    omega = np.geomspace(1e-3, math.pi / dt * (1 - 1e-6), 20000)
    return {
        "gain_margin_db": 20 * math.log10(gm[up].min()) if up.any() else math.inf,
        "gain_margin_lower_db": 20 * math.log10(gm[lo].max()) if lo.any() else -math.inf,
        "phase_margin_deg": float(pm[i]) if i is not None else math.inf,
        "crossover_rad_s": float(wgc[i]) if i is not None else math.nan,
        "disk_margin_alpha": float(ct.disk_margins(L, omega)[0]),
    }


def _assert_margins_match(mine: dict[str, float], audit: dict) -> None:
    """``audit``: an AuditPoint as dict or its JSON (None = infinite)."""

    def num(key: str, none: float) -> float:
        x = audit[key]
        return none if x is None else float(x)

    for key, none in (
        ("gain_margin_db", math.inf),
        ("gain_margin_lower_db", -math.inf),
        ("phase_margin_deg", math.inf),
    ):
        ref = num(key, none)
        if math.isinf(ref):
            assert mine[key] == ref, key
        else:
            assert mine[key] == pytest.approx(ref, abs=TOL_DB_DEG), key
    wc = 2 * math.pi * num("crossover_hz", math.nan)
    assert mine["crossover_rad_s"] == pytest.approx(wc, rel=TOL_OMEGA_REL)
    alpha = num("disk_margin_alpha", math.nan)
    assert mine["disk_margin_alpha"] == pytest.approx(alpha, rel=TOL_ALPHA_REL)


def _point_dict(p) -> dict:
    return {
        k: getattr(p, k)
        for k in (
            "gain_margin_db",
            "gain_margin_lower_db",
            "phase_margin_deg",
            "crossover_hz",
            "disk_margin_alpha",
        )
    }


# ---------------------------------------------------------------------------------------
# The module
# ---------------------------------------------------------------------------------------


def test_loop_is_the_audits_loop_and_round_trips():
    c = get_controller("vla3")
    d = json.loads(json.dumps(loop_json(c, 40.0, 0.5, 5.0), allow_nan=False))
    L0 = closed_loop_at(c, 40.0, 0.5, 5.0, geometry=controller_geometry(c)).L
    L = ct.ss(d["A"], d["B"], d["C"], d["D"], d["dt"])
    for k in "ABCD":
        np.testing.assert_array_equal(getattr(L, k), getattr(L0, k))
    assert L.dt == L0.dt == 0.02
    assert d["format"] == FORMAT and d["sign_convention"] == SIGN_CONVENTION
    assert (d["v"], d["mu"], d["actuator_hz"]) == (40.0, 0.5, 5.0)
    assert d["inputs"] == ["u"] and d["outputs"] == ["-delta"]
    assert d["feedback_inputs"] == ["dy_S", "dy_T", "r"]
    assert d["feedforward_inputs"] == ["rho_ref"]
    assert d["geometry"] == {"d_s": 1.96, "d_t": 2.84}
    back = loop_from_json(d)
    assert back.dt == 0.02 and list(back.input_labels) == ["u"]
    np.testing.assert_array_equal(back.A, L0.A)
    assert loop_from_json(d, w_plane=True).dt == 0


def test_w_plane_form_is_exact():
    """Lw(j nu) = L(exp(j omega dt)), nu = (2/dt) tan(omega dt/2); poles map by the inverse
    bilinear map; against a direct evaluation of a random discrete system."""
    rng = np.random.default_rng(3)
    dt = 0.02
    A = rng.normal(size=(5, 5))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    L = ct.ss(A, rng.normal(size=(5, 1)), rng.normal(size=(1, 5)), [[0.3]], dt)
    Lw = to_w_plane(L)
    assert Lw.dt == 0
    omega = np.geomspace(0.01, 0.999 * math.pi / dt, 40)
    nu = (2 / dt) * np.tan(omega * dt / 2)
    for om, n in zip(omega, nu, strict=True):
        z = np.exp(1j * om * dt)
        ref = (L.C @ np.linalg.solve(z * np.eye(5) - L.A, L.B) + L.D)[0, 0]
        got = (Lw.C @ np.linalg.solve(1j * n * np.eye(5) - Lw.A, Lw.B) + Lw.D)[0, 0]
        assert got == pytest.approx(ref, rel=1e-11)
    p = np.linalg.eigvals(L.A)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(Lw.A)), np.sort_complex((2 / dt) * (p - 1) / (p + 1))
    )
    with pytest.raises(ValueError, match="z = -1"):
        to_w_plane(ct.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], dt))
    with pytest.raises(ValueError, match="discrete"):
        to_w_plane(ct.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))


@pytest.mark.parametrize(
    ("name", "v", "mu", "hz"),
    [("lqg", 40.0, 0.5, 5.0), ("case2", 25.0, 0.7, 10.0), ("vla3", 40.0, 1.0, 5.0)],
)
def test_classical_margins_with_python_control_alone(tmp_path, name, v, mu, hz):
    c = get_controller(name)
    path = tmp_path / "loop.json"
    path.write_text(json.dumps(loop_json(c, v, mu, hz), allow_nan=False))
    d = json.loads(path.read_text())
    p = audit_point(c, v, mu, hz, geometry=controller_geometry(c))
    assert p.stable and math.isfinite(p.gain_margin_lower_db)  # conditionally stable loops
    _assert_margins_match(_margins_python_control(d), _point_dict(p))


def _gain_crossovers_by_evaluation(d: dict) -> tuple[np.ndarray, np.ndarray]:
    """Every gain crossover of the discrete loop of ``d`` in (EPSW, pi/dt) and its phase
    margin [deg], from L(e^{j omega dt}) = C (zI - A)^-1 B + D evaluated with numpy alone
    (no margin routine): sign changes of log|L| on a 20 000-point log grid, each refined by
    ``brentq`` to 1e-14 rad/s."""
    from scipy.optimize import brentq

    A, B, C, D = (np.asarray(d[k], dtype=float) for k in ("A", "B", "C", "D"))
    dt = float(d["dt"])
    n = A.shape[0]

    def L(w: float) -> complex:
        z = np.exp(1j * w * dt)
        return complex((C @ np.linalg.solve(z * np.eye(n) - A, B) + D)[0, 0])

    def log_mag(w: float) -> float:
        return math.log(abs(L(w)))

    grid = np.geomspace(EPSW, math.pi / dt * (1 - 1e-6), 20000)
    f = np.array([log_mag(w) for w in grid])
    idx = np.flatnonzero(np.sign(f[:-1]) != np.sign(f[1:]))
    wgc = np.array([brentq(log_mag, grid[i], grid[i + 1], xtol=1e-14) for i in idx])
    pm = np.array([math.degrees(np.angle(-L(w))) for w in wgc])  # 180 deg + arg L, wrapped
    return wgc, pm


def test_discrete_loop_margin_equals_direct_evaluation_of_the_loop():
    """The audit's phase margin and gain crossover of a discrete loop (frd method on its
    grid) against L(e^{j omega dt}) of the exported loop evaluated directly, and the w-plane
    form's (the exported route for python-control's polynomial method) against both. The
    loop has a single gain crossover above EPSW: a spurious low-frequency crossing, which
    the polynomial method in z reports for loops like this one, would fail the count.
    Tolerances as in the module docstring: the audit's crossing is interpolated on its grid,
    the direct one exact to brentq's 1e-14 rad/s."""
    c = get_controller("case2")
    d = loop_json(c, 40.0, 0.5, 5.0)
    p = audit_point(c, 40.0, 0.5, 5.0, geometry=controller_geometry(c))
    wgc, pm = _gain_crossovers_by_evaluation(d)
    assert len(wgc) == 1, wgc
    assert wgc[0] > 1.0  # well above the double integrator's crossing at omega -> 0
    assert wgc[0] == pytest.approx(2 * math.pi * p.crossover_hz, rel=TOL_OMEGA_REL)
    assert pm[0] == pytest.approx(p.phase_margin_deg, abs=TOL_DB_DEG)
    mine = _margins_python_control(d)
    assert mine["crossover_rad_s"] == pytest.approx(wgc[0], rel=TOL_OMEGA_REL)
    assert mine["phase_margin_deg"] == pytest.approx(pm[0], abs=TOL_DB_DEG)


def test_continuous_idealization_has_no_w_plane():
    c = get_controller("case1")
    st = AuditSettings(control_dt=0.0)
    d = loop_json(c, 30.0, 1.0, 10.0, settings=st)
    assert d["dt"] == 0.0 and d["w_plane"] is None
    L = loop_from_json(d)
    assert L.dt == 0
    p = audit_point(c, 30.0, 1.0, 10.0, geometry=controller_geometry(c), settings=st)
    gm, pm, *_ = ct.stability_margins(ct.ss(d["A"], d["B"], d["C"], d["D"]))
    assert 20 * math.log10(gm) == pytest.approx(p.gain_margin_db, abs=TOL_DB_DEG)
    assert pm == pytest.approx(p.phase_margin_deg, abs=TOL_DB_DEG)
    with pytest.raises(ValueError, match="w_plane"):
        loop_from_json(d, w_plane=True)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        ((0.0, 0.5, 5.0), "v (speed)"),
        ((40.0, 0.0, 5.0), "mu (road adhesion)"),
        ((40.0, 1.5, 5.0), "mu (road adhesion)"),
        ((40.0, 0.5, -5.0), "actuator_hz"),
        ((40.0, 0.5, math.nan), "actuator_hz"),
    ],
)
def test_loop_json_bad_input(args, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        loop_json(get_controller("case1"), *args)


def test_loop_from_json_bad_data():
    d = loop_json(get_controller("case1"), 30.0, 1.0, 10.0)
    with pytest.raises(ValueError, match="format"):
        loop_from_json({**d, "format": "x"})
    with pytest.raises(ValueError, match="'B'"):
        loop_from_json({k: x for k, x in d.items() if k != "B"})
    with pytest.raises(ValueError, match="SISO"):
        loop_from_json({**d, "C": [[1.0, 2.0]]})
    with pytest.raises(ValueError, match="dt"):
        loop_from_json({**d, "dt": -1.0})


def test_grid_loops_follow_audit_grid_order():
    c = get_controller("case1")
    g = grid_loops_json(c, [20.0, 40.0], [0.5, 1.0], [5.0])
    assert [(p["v"], p["mu"], p["actuator_hz"]) for p in g["points"]] == [
        (20.0, 0.5, 5.0),
        (20.0, 1.0, 5.0),
        (40.0, 0.5, 5.0),
        (40.0, 1.0, 5.0),
    ]
    assert g["points"][3]["A"] == loop_json(c, 40.0, 1.0, 5.0)["A"]
    with pytest.raises(ValueError, match="mu"):
        grid_loops_json(c, [20.0], [0.0], [5.0])


# ---------------------------------------------------------------------------------------
# An exactly linear learned policy, through the CLI
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def linear_run(tmp_path_factory):
    return save_run(reference_policy(W_4, env=ENV_4), tmp_path_factory.mktemp("lin") / "run")


def test_linearize_cli_exports_loop_of_learned_policy(linear_run, tmp_path, capsys):
    out = tmp_path / "lin.json"
    args = ["linearize", str(linear_run), "--v", "40", "--mu", "0.5", "--actuator-hz", "5"]
    assert main([*args, "--out", str(out)]) == 0
    assert "loop L (audit)" in capsys.readouterr().out
    data = json.loads(out.read_text())
    d = data["loop"]
    assert (d["v"], d["mu"], d["actuator_hz"], d["dt"]) == (40.0, 0.5, 5.0, 0.02)
    assert data["inputs"] == ["dy_S", "dy_T", "r", "rho_ref"]  # MIMO controller, SISO loop
    assert d["feedback_inputs"] == ["dy_S", "dy_T", "r"] and len(d["B"][0]) == 1
    # the loop the audit of the run directory analyses
    c = resolve_controller(str(linear_run))
    geom = controller_geometry(c)
    assert d["geometry"] == {"d_s": geom.d_s, "d_t": geom.d_t}
    L0 = closed_loop_at(c, 40.0, 0.5, 5.0, geometry=geom).L
    np.testing.assert_array_equal(np.array(d["A"]), L0.A)
    np.testing.assert_array_equal(np.array(d["C"]), L0.C)
    p = audit_point(c, 40.0, 0.5, 5.0, geometry=geom)
    assert p.stable
    _assert_margins_match(_margins_python_control(d), _point_dict(p))


def test_linearize_cli_loop_defaults(linear_run, tmp_path):
    """Without --mu / --actuator-hz the loop is at mu = 1, 10 Hz; --bandwidth-hz is the
    same option as --actuator-hz."""
    out = tmp_path / "a.json"
    assert main(["linearize", str(linear_run), "--v", "30", "--out", str(out)]) == 0
    d = json.loads(out.read_text())["loop"]
    assert (d["v"], d["mu"], d["actuator_hz"]) == (30.0, 1.0, 10.0)
    out2 = tmp_path / "b.json"
    args = ["linearize", str(linear_run), "--v", "30", "--bandwidth-hz", "5", "--out", str(out2)]
    assert main(args) == 0
    d2 = json.loads(out2.read_text())["loop"]
    assert d2["actuator_hz"] == 5.0 and d2["A"] != d["A"]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--mu", "0"], "mu (road adhesion)"),
        (["--mu", "1.5"], "mu (road adhesion)"),
        (["--mu", "nan"], "mu (road adhesion)"),
        (["--actuator-hz", "-5"], "--actuator-hz"),
        (["--actuator-hz", "0"], "--actuator-hz"),
    ],
)
def test_linearize_cli_bad_plant_point(linear_run, tmp_path, capsys, args, needle):
    out = tmp_path / "lin.json"
    assert main(["linearize", str(linear_run), *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lanekeep linearize: error:") and needle in err
    assert len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------
# lanekeep audit --out DIR: loops.json
# ---------------------------------------------------------------------------------------


def test_audit_cli_writes_loops_json(tmp_path, capsys):
    out = tmp_path / "rep"
    args = ["audit", "lqg", "--v", "40", "--mu", "0.5", "--actuator-hz", "5,10"]
    assert main([*args, "--out", str(out)]) == 0
    assert "loops.json" in capsys.readouterr().out
    audit = json.loads((out / "audit.json").read_text())
    loops = json.loads((out / "loops.json").read_text())
    assert loops["controller"] == "lqg" and len(loops["points"]) == len(audit["points"]) == 2
    for d, p in zip(loops["points"], audit["points"], strict=True):
        assert (d["v"], d["mu"], d["actuator_hz"]) == (p["v"], p["mu"], p["actuator_hz"])
        assert d["format"] == FORMAT and d["dt"] == p["dt"] == 0.02
        _assert_margins_match(_margins_python_control(d), p)


@pytest.mark.parametrize(
    ("args", "needle"),
    [(["--mu", "0"], "mu (road adhesion)"), (["--actuator-hz", "-5"], "actuator_hz")],
)
def test_audit_cli_bad_input_writes_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "rep"
    assert main(["audit", "lqg", "--v", "40", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lanekeep audit: error:") and needle in err
    assert len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
