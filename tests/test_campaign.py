"""Campaigns: the same runs on every engine, kill and resume, bad specs, the summary's numbers."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from kbctrl.campaign.runner import RESULTS_FILE, ResultsLog, load_spec, run_campaign, spec_from_dict
from kbctrl.errors import UserError

from conftest import REPO, assert_user_error, run_module

# A short U-turn leg under a drawn cross-current, noise (so the EKF and its seeded
# sensor run) and a drawn thrust mismatch: four runs of 12 s of vessel time.
SMALL = {
    "name": "small",
    "course": "configs/paths/uturn.yaml",
    "runs": 4,
    "seed": 3,
    "t_max_s": 12.0,
    "current": {"kind": "uniform", "north": 0.0, "east": {"dist": "uniform", "low": 0.02, "high": 0.06}},
    "noise": {"position_m": 0.1, "heading_deg": 1.0, "yaw_rate_deg_s": 0.2},
    "plant_scale": {"c_t": {"dist": "normal", "mean": 1.0, "std": 0.1, "low": 0.8, "high": 1.2}},
    "estimator": "ekf-current",
}
TIMING_KEYS = {"solve_ms", "feedback_ms", "preparation_ms", "start_preparation_ms", "wall_s"}


def write_spec(path, data):
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def read_records(out):
    return [json.loads(line) for line in (out / RESULTS_FILE).read_text().splitlines()]


def strip_timing(rec):
    out = {k: v for k, v in rec.items() if k not in TIMING_KEYS}
    # the planner's wall time is a timing too
    out["plan_events"] = [{k: v for k, v in e.items() if k != "plan_ms"} for e in rec.get("plan_events", [])]
    return out


def assert_same(a, b, where="record"):
    """Equal structure and values; floats to 1e-9 (numpy reductions may differ in the last bit)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (where, set(a) ^ set(b))
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert b is not None and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9), (where, a, b)
    else:
        assert a == b, (where, a, b)


@pytest.fixture(scope="module")
def engines(tmp_path_factory):
    """The SMALL campaign on 1 local process, 2 local processes and (if installed) a 2-worker Dask LocalCluster."""
    base = tmp_path_factory.mktemp("engines")
    spec = spec_from_dict(SMALL, "small")
    outs = {}
    engines = [("local1", dict(workers=1)), ("local2", dict(workers=2))]
    try:
        import distributed  # noqa: F401
        engines.append(("dask", dict(workers=2, dask_local=True)))
    except ImportError:
        pass
    for name, kw in engines:
        outs[name] = base / name
        run_campaign(spec, outs[name], **kw)
    return spec, outs


def test_same_spec_and_seed_give_the_same_runs_on_every_engine(engines):
    spec, outs = engines
    runs = {}
    for name, out in outs.items():
        recs = read_records(out)
        assert sorted(r["run_id"] for r in recs) == [0, 1, 2, 3], name
        assert not any("error" in r for r in recs), [r.get("error") for r in recs]
        runs[name] = {r["run_id"]: strip_timing(r) for r in recs}
    for rid in range(4):
        assert_same(runs["local1"][rid], runs["local2"][rid], f"local2 run {rid}")
    # The runs really differ from each other (drawn current, plant, noise seed), so equality means something.
    east = [runs["local1"][i]["scenario"]["current"]["east"] for i in range(4)]
    assert len(set(east)) == 4 and all(0.02 <= e <= 0.06 for e in east)
    assert len({runs["local1"][i]["seed"] for i in range(4)}) == 4
    assert len({round(runs["local1"][i]["cte_rms_m"], 9) for i in range(4)}) == 4
    # The noise was on: the estimator has a non-zero position error.
    assert all(runs["local1"][i]["estimator"]["position_rms_m"] > 0 for i in range(4))
    if "dask" not in outs:
        pytest.skip("dask.distributed is not installed (pip install 'kbctrl[cluster]'): Dask engine not compared")
    for rid in range(4):
        assert_same(runs["local1"][rid], runs["dask"][rid], f"dask run {rid}")


def test_cli_on_a_dask_scheduler_address_gives_the_same_runs(engines, tmp_path):
    # The CLI's tasks must unpickle on a worker that never ran `python -m kbctrl.campaign`.
    distributed = pytest.importorskip("distributed")
    _, outs = engines
    spec = write_spec(tmp_path / "two.yaml", {**SMALL, "runs": 2})
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        proc = run_module("kbctrl.campaign", "--spec", str(spec), "--out", str(tmp_path / "out"),
                          "--dask", cluster.scheduler_address, "--no-plots")
    assert proc.returncode == 0, proc.stderr
    local = {r["run_id"]: strip_timing(r) for r in read_records(outs["local1"])}
    for rec in read_records(tmp_path / "out"):
        assert_same(local[rec["run_id"]], strip_timing(rec), f"remote run {rec['run_id']}")


def test_a_run_is_drawn_from_its_own_seed_and_index_only():
    four = spec_from_dict(SMALL, "small")
    six = spec_from_dict({**SMALL, "runs": 6}, "small")
    other = spec_from_dict({**SMALL, "seed": 4}, "small")
    for a, b in zip(four.tasks, six.tasks):
        assert a.payload == b.payload and a.drawn == b.drawn
    assert four.tasks[0].drawn != other.tasks[0].drawn
    # Changing a constant (the estimator) leaves every draw as it was: paired comparisons.
    plain = spec_from_dict({**SMALL, "estimator": "ekf"}, "small")
    for a, b in zip(four.tasks, plain.tasks):
        assert a.drawn == b.drawn and a.payload["seed"] == b.payload["seed"]
        assert b.payload["estimator"] == "ekf"


def hand_percentile(values, q):
    """Linear interpolation between order statistics (numpy's default), written out."""
    x = sorted(values)
    pos = (len(x) - 1) * q / 100
    lo = math.floor(pos)
    hi = min(lo + 1, len(x) - 1)
    return x[lo] + (x[hi] - x[lo]) * (pos - lo)


def test_summary_numbers_agree_with_the_jsonl(engines, tmp_path):
    spec, outs = engines
    out = outs["local1"]
    summary = json.loads((out / "summary.json").read_text())
    recs = read_records(out)
    limit = 0.05  # a tight extra criterion, so that success and finishing differ
    spec_tight = spec_from_dict({**SMALL, "t_max_s": 12.0, "success": {"cte_rms_m": limit}}, "small")
    assert summary["runs_recorded"] == len(recs) == 4
    assert summary["fidelity"] == summary["plant_fidelity"] == "paper"
    good = [r for r in recs if r["finished"]]
    assert summary["successes"] == len(good)
    assert summary["success_rate"] == pytest.approx(len(good) / 4)
    for q in (5, 50, 95):
        cte = [r["cte_rms_m"] for r in recs]
        assert summary["cte_rms_m"][f"p{q}"] == pytest.approx(hand_percentile(cte, q), rel=1e-12)
        med = [r["solve_ms"]["median"] for r in recs]
        assert summary["solve_ms"]["median"][f"p{q}"] == pytest.approx(hand_percentile(med, q), rel=1e-12)
    assert summary["solve_ms"]["max"] == max(r["solve_ms"]["max"] for r in recs)
    if good:
        assert summary["time_s"]["p50"] == pytest.approx(hand_percentile([r["time_s"] for r in good], 50))
        assert summary["energy_j"]["p95"] == pytest.approx(hand_percentile([r["energy_j"] for r in good], 95))
    else:
        assert summary["time_s"]["n"] == 0 and summary["time_s"]["p50"] is None
    # Resuming a complete campaign with a different success criterion is refused (the spec differs).
    with pytest.raises(UserError, match="spec differs"):
        run_campaign(spec_tight, out, resume=True)


def test_summary_counts_success_by_the_spec_criteria(tmp_path):
    # Hand-made records: the summary must count only finished runs within the spec's limits.
    spec = spec_from_dict({**SMALL, "success": {"cte_max_m": 1.0}}, "small")
    base = {"solve_ms": {"median": 1.0, "p95": 2.0, "p99": 3.0, "max": 4.0}, "solver_failures": 0,
            "cte_rms_m": 0.1, "time_s": 10.0, "energy_j": 5.0}
    recs = [{**base, "run_id": 0, "finished": True, "cte_max_m": 0.5},
            {**base, "run_id": 1, "finished": True, "cte_max_m": 1.5},
            {**base, "run_id": 2, "finished": False, "cte_max_m": 0.2},
            {"run_id": 3, "error": "ValueError: x_br outside [0, L_fin]", "finished": False},
            {**base, "run_id": 0, "finished": False, "cte_max_m": 9.0}]  # a duplicate: ignored
    from kbctrl.campaign.runner import summarise
    s = summarise(spec, recs)
    assert (s["runs_recorded"], s["successes"], s["runs_error"], s["finished"]) == (4, 1, 1, 2)
    assert s["success_rate"] == 0.25
    assert s["failed_runs"] == [1, 2, 3]
    assert s["cte_max_m"]["max"] == 1.5


def test_killed_campaign_resumes_with_every_run_recorded_once(tmp_path):
    spec = write_spec(tmp_path / "kill.yaml", {**SMALL, "runs": 4})
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "kbctrl.campaign", "--spec", str(spec), "--out", str(out),
                             "--workers", "1", "--no-plots", "--quiet"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    results = out / RESULTS_FILE
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if results.exists() and results.read_bytes().count(b"\n") >= 1:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = results.read_bytes()
    n_before = before.count(b"\n")
    assert 1 <= n_before < 4, n_before      # killed mid-campaign
    assert not (out / "summary.json").exists()
    # A kill in the middle of a write would leave a partial line: simulate one.
    with open(results, "ab") as fh:
        fh.write(b'{"run_id": 3, "course": "uturn", "cte_rm')
    done = run_module("kbctrl.campaign", "--spec", str(spec), "--out", str(out), "--resume", "--no-plots")
    assert done.returncode == 0, done.stderr
    after = results.read_bytes()
    assert after.startswith(before)         # the runs recorded before the kill are kept as they were
    recs = [json.loads(line) for line in after.splitlines()]  # every line is whole JSON
    assert sorted(r["run_id"] for r in recs) == [0, 1, 2, 3]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs_recorded"] == 4
    # Resuming a finished campaign runs nothing and records nothing new.
    again = run_module("kbctrl.campaign", "--spec", str(spec), "--out", str(out), "--resume", "--no-plots")
    assert again.returncode == 0 and results.read_bytes() == after
    # Starting over into the same folder without --resume is refused.
    assert_user_error(run_module("kbctrl.campaign", "--spec", str(spec), "--out", str(out)), "--resume")


def test_results_log_cuts_a_partial_last_line(tmp_path):
    path = tmp_path / RESULTS_FILE
    path.write_bytes(b'{"run_id": 0, "x": 1}\n{"run_id": 1, "x"')
    log = ResultsLog(path)
    assert [r["run_id"] for r in log.read()] == [0]
    log.open()
    log.append({"run_id": 1, "x": 2.5, "bad": float("nan")})
    log.close()
    assert path.read_bytes() == b'{"run_id": 0, "x": 1}\n{"run_id":1,"x":2.5,"bad":null}\n'


BAD_SPECS = [
    ({"current": {"kind": "uniform", "north": 0.0, "east": {"dist": "gamma", "k": 2}}}, "unknown distribution 'gamma'"),
    ({"runs": -3}, "runs"),
    ({"course": None}, "course"),
    ({"course": "configs/paths/nowhere.yaml"}, "no such file"),
    ({"speed": 0.1}, "unknown key 'speed'"),
    ({"plant_scale": {"c_t": {"dist": "uniform", "low": 1.2, "high": 0.8}}}, "'low' (1.2) must be less"),
    ({"plant_scale": {"mass": 1.1}}, "plant_scale 'mass'"),
    ({"estimator": "kalman"}, "estimator"),
    ({"current": {"kind": "uniform", "north": 0.0}}, "east"),
    ({"kind": "montecarlo"}, "kind 'montecarlo'"),
    ({"plant_fidelity": "exact"}, "plant_fidelity"),
    ({"fidelity": {"dist": "choice", "values": ["paper", "exact"]}, "runs": 8}, "'fidelity'"),
    ({"plant_terms": {"lift": False}}, "plant_fidelity: coupled"),
    ({"plant_fidelity": "coupled", "plant_terms": {"rudder": True}}, "unknown key 'rudder'"),
    ({"start_offset": {"psi": 10}}, "unknown key 'psi'"),
]


@pytest.mark.parametrize("change, fragment", BAD_SPECS)
def test_bad_spec_gets_one_line_and_exit_2(tmp_path, change, fragment):
    data = {**SMALL, **change}
    if change.get("course", "") is None:
        del data["course"]
    spec = write_spec(tmp_path / "bad.yaml", data)
    out = tmp_path / "out"
    assert_user_error(run_module("kbctrl.campaign", "--spec", str(spec), "--out", str(out)), fragment)
    assert not out.exists()


def test_bad_breakpoint_grid_and_options(tmp_path):
    spec = write_spec(tmp_path / "bp.yaml", {"kind": "breakpoint", "theta_end_deg": [30, 95], "f_hz": 2.0})
    out = tmp_path / "out"
    assert_user_error(run_module("kbctrl.campaign", "--spec", str(spec), "--out", str(out)), "theta_end_deg = 95")
    spec = write_spec(tmp_path / "bp2.yaml", {"kind": "breakpoint", "objective": "turn-radius",
                                              "theta_end_deg": 30, "speed_m_s": 0.1})
    assert_user_error(run_module("kbctrl.campaign", "--spec", str(spec), "--out", str(out)), "speed_m_s")
    good = write_spec(tmp_path / "ok.yaml", SMALL)
    assert_user_error(run_module("kbctrl.campaign", "--spec", str(good), "--workers", "0"), "--workers")
    assert_user_error(run_module("kbctrl.campaign", "--spec", str(good), "--dask", "tcp://x:1", "--dask-local"),
                      "not allowed with")
    assert not out.exists()


def test_dask_missing_is_one_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)   # import distributed -> ImportError
    out = tmp_path / "out"
    with pytest.raises(UserError, match=r"pip install 'kbctrl\[cluster\]'"):
        run_campaign(spec_from_dict(SMALL, "small"), out, dask_local=True)
    assert not out.exists()


def test_breakpoint_sweep_records_the_optimiser_at_each_grid_point(tmp_path, params):
    from kbctrl.breakpoint.optimise import optimise_breakpoint

    spec = spec_from_dict({"kind": "breakpoint", "theta_end_deg": [20, 40], "f_hz": 2.0,
                           "speed_m_s": ["hover", 0.1]}, "bp")
    assert spec.runs == 4
    summary = run_campaign(spec, tmp_path / "bp", workers=1)
    recs = read_records(tmp_path / "bp")
    assert sorted(r["run_id"] for r in recs) == [0, 1, 2, 3]
    for r in recs:
        flow = "hover" if r["speed_m_s"] == "hover" else (r["speed_m_s"], 0.0)
        direct = optimise_breakpoint(params, math.radians(r["theta_end_deg"]), r["f_hz"], "yaw-moment", flow)
        assert r["xbr_opt_m"] == pytest.approx(direct.x_br_m, rel=1e-9)
        assert r["value"] == pytest.approx(direct.value, rel=1e-9)
    assert summary["xbr_opt_frac"]["max"] == pytest.approx(max(r["xbr_opt_frac"] for r in recs))
    from kbctrl.plots.campaign import plot_campaign
    plot_campaign(spec, recs, tmp_path / "bp")
    assert (tmp_path / "bp" / "breakpoint_sweep.png").stat().st_size > 0


def test_spec_takes_the_models_and_draws_them():
    spec = spec_from_dict({**SMALL, "runs": 12, "fidelity": {"dist": "choice", "values": ["paper", "coupled"]},
                           "plant_fidelity": "coupled",
                           "plant_terms": {"lift": {"dist": "choice", "values": [True, False]}, "segment": False}},
                          "models")
    models = [t.payload["fidelity"] for t in spec.tasks]
    assert set(models) == {"paper", "coupled"} and {t.payload["plant_fidelity"] for t in spec.tasks} == {"coupled"}
    lifts = [t.payload["plant_terms"]["lift"] for t in spec.tasks]
    assert set(lifts) == {True, False} and all(t.payload["plant_terms"]["segment"] is False for t in spec.tasks)
    assert [t.drawn["fidelity"] for t in spec.tasks] == models
    assert [t.drawn["plant_terms.lift"] for t in spec.tasks] == lifts
    # plant_terms on a run whose plant is drawn paper is refused, naming the run.
    with pytest.raises(UserError, match=r"run \d+: 'plant_terms' needs plant_fidelity: coupled"):
        spec_from_dict({**SMALL, "runs": 12, "plant_fidelity": {"dist": "choice", "values": ["paper", "coupled"]},
                        "plant_terms": {"lift": False}}, "models")


def test_shipped_specs_are_valid():
    for name in ("current_005", "current_010", "current_010_ekf", "mismatch", "noise", "breakpoint_sweep",
                 "plant_coupled", "coupled_mpc"):
        spec = load_spec(REPO / "configs" / "campaigns" / f"{name}.yaml")
        assert spec.name == name and 1 <= spec.runs <= 50
    c10 = load_spec(REPO / "configs" / "campaigns" / "current_010.yaml")
    east = np.array([t.payload["current"]["east"] for t in c10.tasks])
    north = np.array([t.payload["current"]["north"] for t in c10.tasks])
    assert np.all(east == 0.10) and np.all(np.abs(north) <= 0.01) and np.ptp(north) > 0
    # The no-estimate counterpart draws exactly the same runs.
    plain = load_spec(REPO / "configs" / "campaigns" / "current_010_ekf.yaml")
    assert [t.drawn for t in plain.tasks] == [t.drawn for t in c10.tasks]
    assert {t.payload["estimator"] for t in plain.tasks} == {"ekf"}
    mm = load_spec(REPO / "configs" / "campaigns" / "mismatch.yaml")
    for key in ("c_t", "c_d_surge"):
        x = np.array([t.payload["plant_scale"][key] for t in mm.tasks])
        assert np.all((0.8 <= x) & (x <= 1.2)) and x.min() < 0.9 and x.max() > 1.1

    # The paper-model MPC on the coupled plant, and its counterpart with the coupled model: the same draws.
    pc = load_spec(REPO / "configs" / "campaigns" / "plant_coupled.yaml")
    cm = load_spec(REPO / "configs" / "campaigns" / "coupled_mpc.yaml")
    assert {(t.payload["fidelity"], t.payload["plant_fidelity"]) for t in pc.tasks} == {("paper", "coupled")}
    assert {(t.payload["fidelity"], t.payload["plant_fidelity"]) for t in cm.tasks} == {("coupled", "coupled")}
    assert [t.drawn for t in pc.tasks] == [t.drawn for t in cm.tasks]
    psi = np.array([t.payload["start_offset"]["psi_deg"] for t in pc.tasks])
    assert np.all(np.abs(psi) <= 45.0) and np.ptp(psi) > 45.0


def test_course_on_the_command_line_replaces_the_specs_and_keeps_its_circles(tmp_path):
    # --course runs the spec on another course; the spec's acceptance_radius_m still sets the
    # circles, and the spec copy in the output folder records the override.
    spec = write_spec(tmp_path / "s.yaml", {**SMALL, "runs": 1, "t_max_s": 2.0, "acceptance_radius_m": 0.2})
    out, js = tmp_path / "out", tmp_path / "s.json"
    proc = run_module("kbctrl.campaign", "--spec", str(spec), "--course", "configs/paths/close.yaml", "--out", str(out),
                      "--json", str(js), "--quiet", "--plot", cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(js.read_text())
    assert summary["course"] == "configs/paths/close.yaml"
    assert summary["plots"] and all((out / name).is_file() for name in summary["plots"])
    rec = json.loads((out / RESULTS_FILE).read_text().splitlines()[0])
    assert rec["course"] == "close" and rec["scenario"]["acceptance_radius_m"] == 0.2
    assert "course: configs/paths/close.yaml" in (out / "spec.yaml").read_text()
    assert_user_error(run_module("kbctrl.campaign", "--spec", str(spec), "--course", str(tmp_path / "none.yaml"),
                                 "--quiet", cwd=tmp_path), "none.yaml")
