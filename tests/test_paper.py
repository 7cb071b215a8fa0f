"""``lanekeep paper``: the command end to end, atomic output, and the figure data against
independent evaluations of the paper's closed forms (lanekeep_env.closed_form)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from lanekeep_env import closed_form as cf
from lanekeep_env.params import ActuatorParams, VehicleParams
from studies import paper_data as pd
from studies import paper_report
from studies.cli import main
from studies.paper_figures import FIGURES, FigureSpec

CAR = VehicleParams.table1()
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _cf_eval(num: np.ndarray, den: np.ndarray, omega: float) -> complex:
    s = 1j * omega
    return complex(np.polyval(num, s) / np.polyval(den, s))


def _actuator_eval(f_a_hz: float, omega: float) -> complex:
    """Third-order Butterworth A(jw), written out (eq. 8)."""
    wa, s = 2 * math.pi * f_a_hz, 1j * omega
    return wa**3 / (s**3 + 2 * wa * s**2 + 2 * wa**2 * s + wa**3)


# ----------------------------------------------------------------------------- end to end


def test_paper_command_writes_everything_atomically(tmp_path: Path, capsys) -> None:
    out = tmp_path / "paper"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    (out / "claims.md").write_text("stale")
    t0 = time.perf_counter()
    assert main(["paper", "--out", str(out)]) == 0
    seconds = time.perf_counter() - t0
    assert seconds < 60.0
    captured = capsys.readouterr()
    assert "claims agree" in captured.out
    for spec in FIGURES:  # one progress line per figure on stderr
        assert spec.filename in captured.err
    names = {p.name for p in out.iterdir()}
    expected = {s.filename for s in FIGURES} | set(paper_report.CLAIMS_FILES) | {"keep.txt"}
    assert names == expected
    assert (out / "keep.txt").read_text() == "mine"
    for spec in FIGURES:
        data = (out / spec.filename).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 20_000
    doc = json.loads((out / "claims.json").read_text())
    assert doc["summary"]["n_claims"] == len(doc["claims"]) >= 40
    keys = {
        "id",
        "section",
        "figure",
        "statement",
        "paper_value",
        "computed_value",
        "unit",
        "criterion",
        "agree",
        "source",
        "note",
    }
    for c in doc["claims"]:
        assert keys <= set(c)
        assert isinstance(c["agree"], bool)
    md = (out / "claims.md").read_text()
    assert md != "stale"
    assert all(f"`{c['id']}`" in md for c in doc["claims"])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".paper.tmp")]


def test_paper_out_is_a_file_exits_2(tmp_path: Path, capsys) -> None:
    f = tmp_path / "afile"
    f.write_text("x")
    assert main(["paper", "--out", str(f), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lanekeep paper: error:") and "not a directory" in err
    assert len(err.splitlines()) == 1
    assert f.read_text() == "x"
    assert main(["paper", "--out", str(f / "sub"), "--quiet"]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_failure_leaves_no_files(tmp_path: Path, monkeypatch) -> None:
    def boom():
        raise RuntimeError("plot failed")

    specs = (FIGURES[-1], FigureSpec("broken.png", "", boom, lambda d: d))
    monkeypatch.setattr(paper_report, "FIGURES", specs)
    out = tmp_path / "new"
    with pytest.raises(RuntimeError, match="plot failed"):
        paper_report.write_paper(out, progress=None)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------- the data


@pytest.mark.parametrize(("v", "mu", "d_s"), [(40.0, 1.0, 2.0), (17.5, 1.0, 2.0), (40.0, 1.0, 6.0)])
def test_V_S_bode_matches_closed_form(v: float, mu: float, d_s: float) -> None:
    over_v, over_d = pd.V_S_bode_response()
    fam = over_v if d_s == 2.0 else over_d
    row = fam.values.index(v if fam is over_v else d_s)
    k = 137
    g = _cf_eval(cf.V_S_num(v, mu, d_s, CAR), cf.D_poly(v, mu, CAR), fam.omega[k])
    assert fam.magnitude[row, k] == pytest.approx(abs(g), rel=1e-9)
    assert math.radians(fam.phase_deg[row, k]) == pytest.approx(
        math.atan2(g.imag, g.real), abs=1e-9
    )


def test_V_CG_and_W_bode_match_closed_form() -> None:
    (vcg_v, vcg_mu), (w_v, _) = pd.V_CG_bode_response(), pd.W_bode_response()
    k = 250
    g = _cf_eval(cf.V_CG_num(25.0, 1.0, CAR), cf.D_poly(25.0, 1.0, CAR), vcg_v.omega[k])
    assert vcg_v.magnitude[vcg_v.values.index(25.0), k] == pytest.approx(abs(g), rel=1e-9)
    g = _cf_eval(cf.V_CG_num(40.0, 0.5, CAR), cf.D_poly(40.0, 0.5, CAR), vcg_mu.omega[k])
    assert vcg_mu.magnitude[0, k] == pytest.approx(abs(g), rel=1e-9)
    g = _cf_eval(cf.W_num(10.0, 1.0, CAR), cf.D_poly(10.0, 1.0, CAR), w_v.omega[k])
    assert w_v.magnitude[0, k] == pytest.approx(abs(g), rel=1e-9)


@pytest.mark.parametrize(("v", "mu"), [(10.0, 1.0), (40.0, 0.5), (40.0, 1.0)])
def test_step_initial_and_final_values(v: float, mu: float) -> None:
    fam = pd.step_family_response([(v, mu)], "v", delta_f=0.01, t_end=30.0, n_t=3001)
    assert fam.ay_CG[0, 0] == pytest.approx(mu * CAR.c_f * 0.01 / CAR.M, rel=1e-12)
    assert fam.r[0, 0] == pytest.approx(0.0, abs=1e-15)
    assert fam.ay_CG[0, -1] == pytest.approx(cf.V_CG_0(v, mu, CAR) * 0.01, rel=1e-6)
    r_ss = cf.r_num(v, mu, CAR)[-1] / cf.D_poly(v, mu, CAR)[-1] * 0.01
    assert fam.r[0, -1] == pytest.approx(r_ss, rel=1e-6)


def test_requirement_curves_meet_bound_17_with_equality() -> None:
    req = pd.requirement_response(v=40.0, mu=1.0, d_s=2.0, actuator=ActuatorParams(5.0))
    b = 0.15 / (0.2 * 9.81 / 40.0**2)
    assert req.bound == pytest.approx(b)
    for i, phi in enumerate(req.controller_phases_deg):
        for k in (50, 300, 500):
            c = req.perf_curves[i, k]
            if not np.isfinite(c):
                continue
            w = req.omega[k]
            P = _actuator_eval(5.0, w) * _cf_eval(
                cf.V_S_num(40, 1, 2.0, CAR), cf.D_poly(40, 1, CAR), w
            )
            C = c * np.exp(1j * math.radians(phi))
            H = 40.0**2 / (-(w**2) + C * P)  # eq. (19)
            assert abs(H) == pytest.approx(b, rel=1e-9)
            assert abs(40.0**2 / (-(w**2) + 1.01 * C * P)) < b  # more gain: inside the bound
    # lowest crossover for a 50 deg phase margin: w_c^2 = R / (2 sin 25 deg), R = 0.2 g / 0.15
    R = 0.2 * 9.81 / 0.15
    f_c = math.sqrt(R / (2 * math.sin(math.radians(25.0)))) / (2 * math.pi)
    assert req.f_c_min_hz == pytest.approx(f_c, rel=1e-3)
    # stability line: |C| with |C A V_S| = w^2
    k = 400
    w = req.omega[k]
    P = _actuator_eval(5.0, w) * _cf_eval(cf.V_S_num(40, 1, 2.0, CAR), cf.D_poly(40, 1, CAR), w)
    assert req.stability_line[k] == pytest.approx(w**2 / abs(P), rel=1e-9)
    assert req.phase_pm0_deg[k] == pytest.approx(-math.degrees(np.angle(P)), abs=1e-6)


def test_pole_zero_loci_and_damping_match_closed_form() -> None:
    loci = pd.pole_zero_loci_response("v", [10.0, 40.0], 1.0)
    for i, v in enumerate((10.0, 40.0)):
        poles = np.sort_complex(np.roots(cf.D_poly(v, 1.0, CAR)))
        zeros = np.sort_complex(np.roots(cf.V_CG_num(v, 1.0, CAR)))
        np.testing.assert_allclose(np.sort_complex(loci.poles[i]), poles, rtol=1e-9)
        np.testing.assert_allclose(np.sort_complex(loci.zeros[i]), zeros, rtol=1e-9)
    dd = pd.damping_response([20.0, 40.0], (0.5, 1.0))
    for j, mu in enumerate((0.5, 1.0)):
        for i, v in enumerate((20.0, 40.0)):
            a, b, c = cf.V_CG_num(v, mu, CAR)
            assert dd.D_z[j, i] == pytest.approx(b / (2 * math.sqrt(a * c)), rel=1e-9)
            a, b, c = cf.D_poly(v, mu, CAR)
            assert dd.D_p[j, i] == pytest.approx(b / (2 * math.sqrt(a * c)), rel=1e-9)


def test_bad_inputs_raise_value_errors() -> None:
    with pytest.raises(ValueError, match="mu"):
        pd.requirement_response(mu=1.5)
    with pytest.raises(ValueError, match="parameter"):
        pd.pole_zero_loci_response("d_s", [1.0], 40.0)
    with pytest.raises(ValueError, match="f_lo_hz"):
        pd.default_omega(1.0, 0.1)
