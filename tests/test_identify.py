"""System identification: known parameters recovered from generated logs, bench fits against closed forms,
what cannot be identified, the experiment designer, validation, and the command's files.

The logs are simulated (RK4 at 0.01 s) with known coefficients, sampled at 10 Hz with 1 cm
and 0.5 deg of white noise; the fit starts from the shipped config and knows neither.
"""
import json
import math

import numpy as np
import pytest
import yaml

from kbctrl.errors import UserError, run_cli
from kbctrl.identify import (
    BenchData,
    FitSettings,
    design_experiment,
    excitation_schedule,
    fit_logs,
    fit_percent,
    load_bench,
    load_log,
    parse_columns,
    simulate_log,
    validate_prediction,
    write_bench,
)
from kbctrl.identify import cli as identify_cli
from kbctrl.model.params import load_params
from kbctrl.resources import shipped

from conftest import run_module

KEYS = ("c_t", "c_d_surge", "c_dc", "l_te")


def _truth(params):
    # 10-25 % from the shipped values; l_te only upwards (the shipped 0.15 m is its lower bound, L_fin / 2).
    return params.replace(c_t=0.85 * params.c_t, c_d_surge=1.2 * params.c_d_surge, c_dc=1.15 * params.c_dc,
                          l_te_m=1.2 * params.l_te_m)


def _true_value(truth, key):
    return {"c_t": truth.c_t, "c_d_surge": truth.c_d_surge, "c_dc": truth.c_dc, "l_te": truth.l_te_m,
            "mass": truth.m_kg, "a_surge": truth.a_surge, "a_sway": truth.a_sway, "k_munk": truth.k_munk}[key]


def _logs(truth, fidelity, n, duration_s, seed=0, **kwargs):
    return [simulate_log(truth, excitation_schedule(truth, duration_s, seed=seed + i), duration_s, fidelity,
                         seed=100 + seed + i, name=f"log{i}.csv", **kwargs) for i in range(n)]


def _assert_recovered(res, truth, rel_tol):
    for k in res.keys:
        true = _true_value(truth, k)
        lo, hi = res.ci95[k]
        assert lo <= true <= hi, (k, true, res.values[k], res.ci95[k])
        assert abs(res.values[k] / true - 1) < rel_tol, (k, true, res.values[k])
        assert res.std[k] < 0.05 * true, (k, res.std[k])


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_known_coefficients_are_recovered_within_their_intervals(params, fidelity):
    truth = _truth(params)
    logs = _logs(truth, fidelity, 2, 90.0)
    res = fit_logs(params, KEYS, logs, fidelity)
    assert res.converged and res.identifiable and not res.unidentifiable
    _assert_recovered(res, truth, 0.05)
    # The noise is estimated from the residuals: 1 cm and 0.5 deg went in.
    assert res.noise_estimated["x_m"] and abs(res.noise["x_m"] / 0.01 - 1) < 0.1
    assert abs(res.noise["psi_deg"] / 0.5 - 1) < 0.1
    assert abs(res.residual_rms["y_m"] / 0.01 - 1) < 0.1
    # Correlations are a symmetric matrix with a unit diagonal.
    assert np.allclose(res.correlation, res.correlation.T) and np.allclose(np.diag(res.correlation), 1)
    assert np.all(np.diff(res.singular_values) <= 0)


def test_a_coupled_only_coefficient_and_uneven_samples(params):
    # k_munk (the Munk moment's reduction) exists in the coupled fidelity only; samples 10 Hz +- 40 %.
    truth = params.replace(k_munk=0.55, c_t=0.45)
    logs = _logs(truth, "coupled", 2, 60.0, seed=7, jitter=0.8)
    assert np.ptp(np.diff(logs[0].t_s)) > 0.05
    res = fit_logs(params, ("c_t", "k_munk"), logs, "coupled", settings=FitSettings(interval_s=4.0))
    _assert_recovered(res, truth, 0.05)
    with pytest.raises(UserError, match="coupled fidelity only"):
        identify_cli.parse_fit_keys("c_t,k_munk", "paper")


def test_mass_with_both_added_masses_is_not_identifiable(params):
    truth = params.replace(m_kg=2.9, a_sway=1.2)
    logs = _logs(truth, "paper", 2, 90.0)
    res = fit_logs(params, ("mass", "a_surge", "a_sway"), logs, "paper")
    assert not res.identifiable
    (d,) = res.unidentifiable
    assert d.kind == "structural" and set(d.parameters) == {"mass", "a_surge", "a_sway"}
    assert set(d.seen) == {"m (1 + a_surge)", "m (1 + a_sway)"}
    assert "only m (1 + a_surge) and m (1 + a_sway)" in d.text
    # The smallest singular value is zero to rounding, against the other two.
    assert res.singular_values[-1] < 1e-6 * res.singular_values[0] and res.singular_values[1] > 1
    assert all(res.std[k] is None and res.ci95[k] is None for k in res.keys)
    # The unseen move keeps both effective masses: d ln m + a / (1 + a) d ln a = 0 for each added mass.
    change = d.change_percent
    for a in ("a_surge", "a_sway"):
        value = res.values[a]
        assert change["mass"] + value / (1 + value) * change[a] == pytest.approx(0, abs=1e-3)
    # What can be fitted is: the surge mass, which the surge steps see best, matches the truth.
    v = res.values
    assert v["mass"] * (1 + v["a_surge"]) == pytest.approx(truth.m_kg * (1 + truth.a_surge), rel=0.02)


def _closed_form_tow(params, speed, c_d):
    # docs/model.md: X_uu = 1/2 rho C_D,surge (pi H_hull W_hull / 4); the tow holds X_uu |U| U.
    return 0.5 * params.rho_kg_m3 * c_d * math.pi * params.h_hull_m * params.w_hull_m / 4 * speed * np.abs(speed)


def _closed_form_thrust(params, f, lam, speed, c_t, c_d):
    # Straight fin (x_br = 0): F1 = k L_fin w|w|, w = f lambda - U, k = 1/2 C_t rho 2 H_fin sin(theta); minus the drag.
    w = f * lam - speed
    k = 0.5 * c_t * params.rho_kg_m3 * 2 * params.h_fin_m * math.sin(params.theta_rad)
    return k * params.l_fin_m * w * np.abs(w) - _closed_form_tow(params, speed, c_d)


def test_tow_and_thrust_fits_equal_the_closed_form_least_squares(params):
    rng = np.random.default_rng(3)
    speed = np.linspace(0.05, 0.45, 12)
    tow = BenchData("tow.csv", "tow", np.zeros(12), np.full(12, np.nan), speed,
                    _closed_form_tow(params, speed, 0.62) + 0.002 * rng.standard_normal(12))
    f, lam = np.meshgrid([0.5, 1.0, 1.5, 2.0, 2.5, 3.0], [0.15, 0.30])
    f, lam = f.ravel(), lam.ravel()
    u = np.tile([0.0, 0.1], 6)
    thrust = BenchData("thrust.csv", "thrust", f, lam, u,
                       _closed_form_thrust(params, f, lam, u, 0.43, 0.62) + 0.003 * rng.standard_normal(12))

    # Tow alone: C_D,surge by one-parameter least squares, F = C_D q.
    res = fit_logs(params, ("c_d_surge",), tow=tow)
    q = _closed_form_tow(params, speed, 1.0)
    c_d = np.sum(q * tow.force_n) / np.sum(q * q)
    s2 = np.sum((tow.force_n - c_d * q) ** 2) / (12 - 1)
    assert res.values["c_d_surge"] == pytest.approx(c_d, rel=1e-7)
    assert res.std["c_d_surge"] == pytest.approx(math.sqrt(s2 / np.sum(q * q)), rel=1e-4)

    # Thrust stand alone: linear in (C_t, C_D,surge), F = C_t a - C_D b.
    res = fit_logs(params, ("c_t", "c_d_surge"), thrust=thrust)
    X = np.column_stack([_closed_form_thrust(params, f, lam, u, 1.0, 0.0), -_closed_form_tow(params, u, 1.0)])
    beta, rss, *_ = np.linalg.lstsq(X, thrust.force_n, rcond=None)
    cov = rss[0] / (12 - 2) * np.linalg.inv(X.T @ X)
    assert [res.values["c_t"], res.values["c_d_surge"]] == pytest.approx(beta, rel=1e-7)
    assert [res.std["c_t"], res.std["c_d_surge"]] == pytest.approx(np.sqrt(np.diag(cov)), rel=1e-4)
    assert res.correlation[0, 1] == pytest.approx(cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]), rel=1e-4)

    # Both together hold the truth; the tow alone cannot see C_t at all.
    res = fit_logs(params, ("c_t", "c_d_surge"), tow=tow, thrust=thrust)
    assert res.identifiable
    for key, true in (("c_t", 0.43), ("c_d_surge", 0.62)):
        assert res.ci95[key][0] < true < res.ci95[key][1]
    res = fit_logs(params, ("c_t", "c_d_surge"), tow=tow)
    assert not res.identifiable and res.std["c_t"] is None and res.std["c_d_surge"] is not None
    assert res.unidentifiable[0].parameters == ("c_t",)


def test_the_designer_predicts_the_intervals_a_fit_then_gives(params):
    design = design_experiment(params, ("c_t", "c_dc", "l_te"), 120.0, candidates=2)
    pred = design.predicted
    assert pred.identifiable and len(design.scores) == 2 and design.extent_m > 1
    assert design.scores[design.seed] == min(design.scores.values())
    # Run the designed schedule on the vessel, log it with the noise the design assumed, fit it.
    log = simulate_log(params, design.schedule, 120.0, seed=5)
    start = params.replace(c_t=0.6, c_dc=0.7, l_te_m=0.17)
    res = fit_logs(start, ("c_t", "c_dc", "l_te"), [log])
    for k in pred.keys:
        assert res.std[k] == pytest.approx(pred.std[k], rel=0.25), k
    # The schedule respects the actuator coupling and turns both ways at several breaking points.
    a = np.asarray(design.schedule.inputs)
    turns = a[a[:, 1] > 0]
    assert np.all(turns[:, 1] * np.abs(np.tan(turns[:, 2])) <= params.coupling_limit_m + 1e-12)
    assert (turns[:, 2] > 0).any() and (turns[:, 2] < 0).any() and len(np.unique(turns[:, 1])) >= 3
    assert (a[:, 0] < 0).any()                              # reversals
    unseen = design_experiment(params, ("mass", "a_surge", "a_sway"), 60.0, candidates=1)
    assert not unseen.predicted.identifiable


def test_validation_scores_the_true_model_above_the_shipped_one(params):
    truth = _truth(params)
    logs = _logs(truth, "paper", 1, 60.0, seed=11)
    good = validate_prediction(truth, logs, horizon_s=10.0)
    bad = validate_prediction(params, logs, horizon_s=10.0)
    for c in ("x", "y", "psi"):
        assert good["fit_percent"][c] > 95 and good["fit_percent"][c] > bad["fit_percent"][c]
    (pred,) = good["predictions"]
    # Every prediction is at least 10 s (and less than 10.5 s) ahead of the data that started it.
    assert pred["t_s"].min() >= 3.0 + 10.0 - 1e-9


def test_fit_percent_by_hand():
    y = np.array([[0.0, 1.0, 0.0], [1.0, 3.0, 0.2], [2.0, 5.0, 0.4]])
    y_hat = y + np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.1, 0.0, 2 * np.pi]])  # a whole turn is no error
    fp = fit_percent(y, y_hat)
    assert fp["x"] == pytest.approx(100 * (1 - math.sqrt(0.02) / math.sqrt(2.0)))
    assert fp["y"] == pytest.approx(100.0) and fp["psi"] == pytest.approx(100.0)


def _write(tmp_path, logs):
    paths = []
    for lg in logs:
        paths.append(lg.to_csv(tmp_path / lg.name))
    return paths


def test_the_command_writes_a_config_every_command_loads(params, tmp_path, capsys):
    truth = _truth(params)
    fit_paths = _write(tmp_path, _logs(truth, "paper", 2, 60.0))
    (check,) = _write(tmp_path, [simulate_log(truth, excitation_schedule(truth, 40.0, seed=9), 40.0, seed=9,
                                              name="check.csv")])
    out, report, figs = tmp_path / "fitted.yaml", tmp_path / "report.json", tmp_path / "figs"
    args = ["--fit", ",".join(KEYS), "--validate", str(check), "--out", str(out), "--json", str(report),
            "--plot", str(figs)]
    for p in fit_paths:
        args += ["--log", str(p)]
    with pytest.raises(SystemExit) as exc:
        run_cli(identify_cli.main, args)
    assert exc.value.code == 0
    printed = capsys.readouterr().out
    assert "identifiable: yes" in printed and "validation, 10 s ahead" in printed
    rep = json.loads(report.read_text())
    assert set(rep) >= {"parameters", "identifiable", "singular_values", "unidentifiable", "correlation",
                        "residual_rms", "validation", "wall_s"}
    assert set(rep["parameters"]["c_t"]) == {"value", "std", "ci95", "initial"}
    assert min(rep["validation"]["fit_percent"].values()) > 90
    fitted = load_params(out)
    for k in KEYS:
        value = rep["parameters"][k]["value"]
        assert getattr(fitted, {"l_te": "l_te_m"}.get(k, k)) == pytest.approx(value, rel=1e-9)
    raw = yaml.safe_load(out.read_text())
    assert raw["c_t"]["source"].startswith("fitted by kbctrl.identify") and "95 % interval" in raw["c_t"]["source"]
    assert raw["mass"] == yaml.safe_load(shipped("knifebot.yaml").read_text())["mass"]
    assert {p.name for p in figs.iterdir()} == {"parameters.png", "paths.png", "headings.png", "residuals.png",
                                                 "validation.png"}
    proc = run_module("kbctrl.sim", "--config", str(out), "--t-end", "2", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr


def test_a_simulated_runs_trajectory_is_a_log(params, tmp_path):
    # kbctrl.sim's own trajectory.csv (100 Hz, velocities and forces included), fitted from a wrong start.
    proc = run_module("kbctrl.sim", "--t-end", "16", "--turn-at", "5", "--theta-end", "40", "--out", "runs/turn",
                      "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    log = load_log(tmp_path / "runs/turn/trajectory.csv", params)
    assert log.velocity is not None and log.n == 1601
    start = params.replace(c_t=0.6, l_te_m=0.18)
    res = fit_logs(start, ("c_t", "l_te"), [log], settings=FitSettings(interval_s=5.0))
    assert res.values["c_t"] == pytest.approx(params.c_t, rel=1e-4)
    assert res.values["l_te"] == pytest.approx(params.l_te_m, rel=1e-3)


def test_design_command_writes_a_schedule(tmp_path, capsys):
    out = tmp_path / "inputs.csv"
    with pytest.raises(SystemExit) as exc:
        run_cli(identify_cli.main, ["--design", "--duration-s", "60", "--fit", "c_t,c_d_surge", "--out", str(out),
                                    "--json", str(tmp_path / "design.json")])
    assert exc.value.code == 0
    assert "predicted std" in capsys.readouterr().out
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    assert out.read_text().splitlines()[0] == "t_s,f_hz,x_br_m,alpha_rad"
    assert rows[0, 0] == 0 and rows[-1, 0] == 60 and np.all(rows[-1, 1:] == 0) and np.all(np.diff(rows[:, 0]) > 0)
    assert json.loads((tmp_path / "design.json").read_text())["identifiable"] is True


def test_columns_are_mapped_and_bench_files_read(params, tmp_path):
    log = _logs(params, "paper", 1, 5.0)[0]
    path = log.to_csv(tmp_path / "a.csv")
    text = path.read_text().replace("t_s,", "time,", 1).replace("psi_rad", "yaw")
    path.write_text(text)
    with pytest.raises(UserError, match="missing column 't_s'"):
        load_log(path, params)
    mapped = load_log(path, params, parse_columns("t_s=time,psi_rad=yaw"))
    assert np.allclose(mapped.y, log.y, atol=1e-8) and np.allclose(mapped.inputs, log.inputs)
    for bad in ("t_s", "speed=time", "t_s=a,t_s=b"):
        with pytest.raises(UserError):
            parse_columns(bad)
    data = BenchData("b", "thrust", np.array([1.0, 2.0]), np.array([0.15, 0.3]), np.zeros(2), np.array([0.1, 0.5]))
    back = load_bench(write_bench(tmp_path / "thrust.csv", data), "thrust")
    assert np.allclose(back.force_n, data.force_n) and np.allclose(back.wavelength_m, data.wavelength_m)
