"""The NMPC in closed loop: courses finished, constraints held in every logged step, failures survived."""
import json
import math

import numpy as np
import pytest

from kbctrl.errors import ConfigError, UserError
from kbctrl.model.fin import ray_positions
from kbctrl.mpc.course import Course, load_course
from kbctrl.mpc.mission import run_mission
from kbctrl.mpc.nmpc import IpoptSolver, PathMPC, RTISolver, build_ocp, load_mpc_settings
from kbctrl.mpc.qp import HPIPMBackend

from conftest import REPO, assert_user_error, run_module

PATHS = REPO / "configs" / "paths"
TOL = 1e-9  # constraint tolerance on logged inputs


@pytest.fixture(scope="module")
def settings(params):
    return load_mpc_settings(params=params)


@pytest.fixture(scope="module")
def runs(params, settings):
    cache = {}

    def get(name, **kw):
        key = (name, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = run_mission(params, load_course(PATHS / f"{name}.yaml"), settings, **kw)
        return cache[key]
    return get


@pytest.mark.parametrize("name,cte_max", [("square", 2.0), ("zigzag", 2.5), ("uturn", 2.0),
                                          ("behind", 3.5), ("close", 5.0)])
def test_course_finished(runs, name, cte_max):
    # "close" has to leave the line on purpose: its first waypoint lies inside the turning circle.
    res = runs(name)
    s = res.summary()
    assert s["finished"] and s["waypoints_reached"] == s["waypoints_total"]
    assert s["time_s"] < res.t_max_s
    assert s["cte_max_m"] < cte_max
    # each waypoint was reached in order, each within its acceptance circle
    assert np.all(np.diff(res.reached_at_s) > 0)
    traj = res.trajectory
    for (x, y), r, t in zip(res.course.waypoints_m, res.course.radii_m, res.reached_at_s):
        k = int(math.ceil(t / traj.dt_s - 1e-9))  # the entry is interpolated within a 0.01 s step
        assert math.hypot(traj.states[k, 0] - x, traj.states[k, 1] - y) <= r + 1e-9


def check_logged_inputs(res, settings, params):
    a = res.log_inputs
    f, x_br, alpha = a.T
    assert np.all(f >= settings.f_min_hz - TOL) and np.all(f <= settings.f_max_hz + TOL)
    assert np.all(x_br >= -TOL) and np.all(x_br <= params.l_fin_m + TOL)
    assert np.all(x_br * np.abs(np.tan(alpha)) <= params.h_ref_m * math.sin(params.theta_end_max_rad) + TOL)
    a0 = np.array([0.0, settings.x_br_nominal_m, 0.0])
    steps = np.abs(np.diff(np.vstack([a0, a]), axis=0))
    limits = np.array([settings.rate_f_hz_s, settings.rate_x_br_m_s, math.radians(settings.rate_alpha_deg_s)])
    assert np.all(steps <= limits * settings.dt_s + TOL)
    # and the plant really received these inputs, held between samples
    n_sub = int(round(settings.dt_s / res.trajectory.dt_s))
    np.testing.assert_array_equal(res.trajectory.inputs[:-1:n_sub], a)


@pytest.mark.parametrize("name", ["square", "zigzag", "close"])
def test_constraints_hold_in_every_logged_step(runs, settings, params, name):
    res = runs(name)
    check_logged_inputs(res, settings, params)
    s = res.summary()
    # The applied inputs meet every constraint exactly (projection); the solver's own first
    # input, before projection, meets the hard bounds and rate limits to the QP's tolerance.
    assert s["applied_constraint_violation"] <= TOL
    assert s["max_constraint_violation"] <= 1e-4
    assert s["solver_inaccurate"] == 0
    # every QP after the first was started hot (HPIPM, the shipped default); none had to be redone cold
    # here, and the counts are the solves': one a step, more after the preparation's iterations
    hot = s["qp_hot_start"]
    assert hot is not None and hot["cold_fallbacks"] == 0 and hot["hot_solves"] >= s["n_steps"] - 1
    # the summary says which BLASFEO HPIPM ran on, as the driver of this process linked it
    from kbctrl.mpc.qp import hpipm_blasfeo
    assert s["qp_blasfeo"] == hpipm_blasfeo() and s["qp_blasfeo"].startswith("BLASFEO ")
    # the controller does use all three inputs (alpha's peak is the run's: 19.8 deg on square at the
    # plan's 0.2 m/s, 20+ at 0.14; the plan's arcs, at 1.5 times the minimum radius, need well under
    # the largest deflection)
    assert np.ptp(res.log_inputs[:, 0]) > 0.5 and np.ptp(res.log_inputs[:, 1]) > 0.01
    assert np.max(np.abs(res.log_inputs[:, 2])) > math.radians(12)


def test_rays_keep_x_br_on_a_ray(runs, settings, params):
    res = runs("uturn", rays=True)
    assert res.summary()["finished"]
    rays = ray_positions(params)
    assert np.all(np.min(np.abs(res.log_inputs[:, [1]] - rays[None, :]), axis=1) < 1e-12)
    check_logged_inputs(res, settings, params)


def test_forced_solver_failure_is_survived_and_counted(params, settings):
    course = load_course(PATHS / "uturn.yaml")
    mpc = PathMPC(params, settings, course)
    forced = range(60, 68)
    mpc.force_failure_at(forced)
    res = run_mission(params, course, settings, mpc=mpc)
    s = res.summary()
    assert s["finished"]
    assert s["solver_failures"] >= len(forced)
    assert all(res.log_status[k] == "forced failure (test)" and not res.log_ok[k] for k in forced)
    check_logged_inputs(res, settings, params)


def test_time_limit_ends_an_unfinished_run(params, settings):
    res = run_mission(params, load_course(PATHS / "square.yaml"), settings, t_max_s=20.0)
    s = res.summary()
    assert not s["finished"] and s["waypoints_reached"] == 0
    assert s["time_s"] == pytest.approx(20.0) and s["n_steps"] == math.ceil(20.0 / settings.dt_s)


def test_the_horizon_covers_the_model_s_yaw_reversal(params):
    # At least horizon_yaw_reversals times the yaw reversal time at the plan's wave frequency: the
    # paper model (3.8 s) keeps the 25 stages, the coupled one, whose yaw runs on, gets more; and a
    # controller of that model runs them (its OCP, its settings, the summary).
    from kbctrl.mpc.nmpc import speed_per_hz
    from kbctrl.sim.steady import yaw_reversal_s
    s = load_mpc_settings(params=params)
    f_plan = s.plan_speed_m_s / speed_per_hz(params)
    t = {fid: yaw_reversal_s(params, f_plan, s.alpha_max_deg, fid) for fid in ("paper", "coupled")}
    assert s.horizon_yaw_reversals * t["paper"] < s.horizon * s.dt_s < s.horizon_yaw_reversals * t["coupled"]
    assert s.stages(params, "paper") == s.horizon == 25
    n = math.ceil(s.horizon_yaw_reversals * t["coupled"] / s.dt_s)
    assert s.stages(params, "coupled") == n and n * s.dt_s >= s.horizon_yaw_reversals * t["coupled"] > (n - 1) * s.dt_s
    assert s.replace(horizon_yaw_reversals=0.0).stages(params, "coupled") == 25
    assert s.replace(horizon=n + 5).stages(params, "coupled") == n + 5
    # a slower wave: the same vessel reverses its yaw more slowly, and is planned slower
    slow = s.replace(plan_speed_m_s=0.1)
    assert slow.stages(params, "coupled") == math.ceil(s.horizon_yaw_reversals * t["coupled"] * 2.0 / s.dt_s - 1e-9)
    course = Course.from_waypoints([(2.0, 0.0)], acceptance_radius_m=0.3)
    mpc = PathMPC(params, s, course, fidelity="coupled")
    assert mpc.ocp.N == mpc.settings.horizon == n and len(mpc.ocp.iz) == n + 1
    summary = run_mission(params, course, s, fidelity="coupled", t_max_s=2.0).summary()
    assert summary["horizon"] == n and summary["horizon_s"] == pytest.approx(n * s.dt_s)


def test_a_replan_extends_the_default_time_limit_up_to_twice_the_first():
    from kbctrl.mpc.mission import replanned_t_max_s
    # by hand: twice the new plan plus a minute from the replan, kept if shorter, capped at twice the first
    assert replanned_t_max_s(100.0, 100.0, 50.0, 40.0) == pytest.approx(190.0)
    assert replanned_t_max_s(100.0, 100.0, 10.0, 10.0) == pytest.approx(100.0)   # 90 s: the limit stays
    assert replanned_t_max_s(190.0, 100.0, 60.0, 100.0) == pytest.approx(200.0)


def test_a_vessel_whose_backing_fails_finishes_forwards_within_the_extended_limit(tmp_path):
    # A vessel the project does not ship (hull 0.70 m, fin 0.45 x 0.10 m, 8 kg), coupled fidelity, on
    # the slalom: its backing legs after forward arcs fail, three stuck replans later it plans forwards
    # only at t = 119 s, a 173 s plan, past the first limit (282.8 s = 2 x 111.3 + 60). The replan's
    # limit lets it finish (297.7 s, measured); an explicit limit is kept as given. That is with the
    # 10 s horizon of 25 stages alone (horizon_yaw_reversals 0), the QP feedback and no cusp hold: with the
    # default horizon over 1.6 of its yaw reversal times (39 stages) it backs well enough to finish in 137.2 s
    # after one replan, with the sensitivity feedback at 25 stages in 189.2 s, with the cusp hold in
    # 197.1 s, and aborting the approaches its prediction misses (plan_abort_stages) in 220.1 s, inside
    # the first limit (measured).
    import yaml

    from kbctrl.model.params import load_params
    data = yaml.safe_load((REPO / "configs" / "knifebot.yaml").read_text())
    for key, value in dict(l_hull=0.70, w_hull=0.11, h_hull=0.18, l_fin=0.45, h_fin=0.10, l_te=0.25,
                           h_ref=0.05, mass=8.0, i_z=0.33).items():
        data[key]["value"] = value
    (tmp_path / "large.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    large = load_params(tmp_path / "large.yaml")
    settings = load_mpc_settings(params=large).replace(horizon_yaw_reversals=0.0, rti_feedback="qp",
                                                       plan_cusp_hold=False, plan_abort_stages=0,
                                                       plan_pass_within=0.0)   # (off centre: 412.6 s, 9 replans)
    res = run_mission(large, load_course("slalom"), settings, fidelity="coupled")
    s = res.summary()
    assert s["horizon"] == 25
    first = 2.0 * s["planned_time_s"] + 60.0
    assert s["finished"] and s["replans"] >= 3 and s["time_s"] > first and first < s["t_max_s"] <= 2 * first
    held = run_mission(large, load_course("slalom"), settings, fidelity="coupled", t_max_s=first).summary()
    assert not held["finished"] and held["t_max_s"] == first and held["time_s"] == pytest.approx(first, abs=0.4)


def _square_nlp(params, settings):
    """One NLP on the square course: its OCP, the initial plan, the parameters and IPOPT's solution."""
    st = settings.replace(osqp_eps=1e-6, osqp_max_iter=50000, guidance="los", sqp_step_tol=0.0)
    mpc = PathMPC(params, st, load_course(PATHS / "square.yaml"))
    s = np.array([5.0, 0.4, math.radians(-10), 0.14, 0.0, 0.0])
    mpc.a_prev = np.array([1.7, 0.04, 0.05])
    w = mpc._initial_plan(s)
    o = mpc.ocp
    xy = np.array([w[iz[:2]] for iz in o.iz])
    P = o.parameters(np.r_[s, mpc.a_prev], mpc.guidance.stage_params(xy, s[:2], s[2]))
    w_ip, info = IpoptSolver(o).solve(w, P)
    assert info.ok
    return o, w, P, w_ip


def test_sqp_iterations_converge_to_the_ipopt_solution(params, settings):
    # Two methods on the same NLP: repeated Gauss-Newton SQP steps (the RTI's QP, iterated)
    # reach the KKT point IPOPT finds, from the same state and warm start. The step damping
    # (rti_step_damping) slows the iterations down but leaves their fixed point where it is.
    assert settings.rti_step_damping > 0
    o, w, P, w_ip = _square_nlp(params, settings)
    rti = RTISolver(o)
    costs = []
    for _ in range(40):
        w, step = rti.iterate(w, P)
        assert step.ok, step.status
        costs.append(float(o.cost(w, P)))
    assert costs[-1] == pytest.approx(float(o.cost(w_ip, P)), rel=1e-4)
    assert abs(costs[-1] - costs[-2]) < 1e-6 * costs[-1]  # a fixed point, not a passing value
    np.testing.assert_allclose(w[o.ia[0]], w_ip[o.ia[0]], atol=1e-3)


def test_cli_writes_log_summary_and_plots(tmp_path):
    out = tmp_path / "run"
    proc = run_module("kbctrl.mpc", "--waypoints", str(PATHS / "uturn.yaml"), "--out", str(out), "--plot",
                      "--json", str(tmp_path / "summary.json"))
    assert proc.returncode == 0, proc.stderr
    assert "finished" in proc.stdout
    data = json.loads((tmp_path / "summary.json").read_text())
    for key in ("waypoints_reached", "waypoints_total", "time_s", "cte_rms_m", "cte_max_m", "energy_j",
                "solver_failures", "n_steps", "horizon", "dt_s", "max_constraint_violation"):
        assert isinstance(data[key], (int, float)) and math.isfinite(data[key]), key
    assert data["finished"] is True and data["waypoints_reached"] == data["waypoints_total"] == 3
    assert data["fidelity"] == data["plant_fidelity"] == "paper" and data["plant_terms"] is None
    # the honest figures: the solver's own input, the applied one, inaccurate solves, the RTI's gap,
    # and the planner's own time (the planned guidance is the default)
    assert 0.0 <= data["max_constraint_violation"] <= 1e-4 and data["applied_constraint_violation"] == 0.0
    assert data["solver_inaccurate"] == 0 and data["guidance"] == "plan" and data["replans"] == 0
    assert data["missed_approaches"] == data["aborted_approaches"] == data["kept_plans"] == 0
    assert data["waypoint_rule"] == "circle" and data["waypoint_final_gate"] is True
    gap = data["rti_cost_gap"]
    assert set(gap) >= {"median", "p95", "max", "samples", "abs_median", "abs_p95", "nlp_cost_median"}
    assert gap["nlp_cost_median"] >= 0.0   # least squares plus an L1 on nonnegative slacks
    speed = load_mpc_settings().plan_speed_m_s
    assert data["planned_time_s"] > 0.9 * 20.0 / speed   # 20 m of legs at the plan's speed, at the least
    assert set(data["solve_ms"]) == {"median", "p95", "p99", "max"}
    assert all(isinstance(v, float) and v > 0 for v in data["solve_ms"].values())
    assert data["horizon"] * data["dt_s"] >= 5.0
    assert json.loads((out / "summary.json").read_text())["n_steps"] == data["n_steps"]
    log = np.genfromtxt(out / "log.csv", delimiter=",", names=True, dtype=None, encoding=None)
    assert len(log) == data["n_steps"]
    for col in ("t_s", "x_m", "y_m", "psi_rad", "u_m_s", "v_m_s", "r_rad_s", "f_hz", "x_br_m", "alpha_rad",
                "cross_track_m", "solve_ms", "solver_status"):
        assert col in log.dtype.names
    for png in ("path.png", "states.png", "inputs.png", "solve_times.png"):
        assert (out / png).stat().st_size > 10_000


@pytest.mark.parametrize("name", ["behind", "close"])
def test_coupled_fidelity_finishes_against_the_unstable_plant(params, settings, name):
    # The coupled plant is directionally unstable at cruise (with the fin straight it spirals);
    # the coupled-model MPC must turn round (behind) or open the distance (close) and still finish,
    # with the waypoint LOS guidance (its turn-round and escape rules).
    from kbctrl.sim.simulator import Simulator
    course = load_course(PATHS / f"{name}.yaml")
    settings = settings.replace(guidance="los")
    res = run_mission(params, course, settings, fidelity="coupled")
    s = res.summary()
    assert s["fidelity"] == s["plant_fidelity"] == "coupled" and all(s["plant_terms"].values())
    # (with the LOS guidance, at the coupled model's 36-stage horizon, measured: close 97.2 s of a
    # 188.6 s limit, behind 98.8 of 274.3; at 25 stages 80.6 and 119.3)
    assert s["finished"] and s["time_s"] < 0.6 * res.t_max_s and s["solver_failures"] == 0
    check_logged_inputs(res, settings, params)
    # The plant really was the coupled model: its inputs replayed in a coupled simulator give its
    # trajectory again, and in the paper model a different one.
    from kbctrl.sim.simulator import Schedule
    tr = res.trajectory
    sched = Schedule(tuple(res.log_t_s), tuple(map(tuple, res.log_inputs)))
    t_end = res.log_t_s[-1] + settings.dt_s
    n = int(round(t_end / tr.dt_s))
    again = Simulator(params, "coupled").run(tr.states[0], sched, t_end)
    np.testing.assert_allclose(again.states[:n + 1], tr.states[:n + 1], atol=1e-9)
    paper = Simulator(params, "paper").run(tr.states[0], sched, t_end)
    assert np.max(np.hypot(*(paper.states[:n + 1, :2] - tr.states[:n + 1, :2]).T)) > 1.0
    # The guidance used the coupled model's turning circle, not the paper's.
    from kbctrl.sim.steady import min_turn_radius
    mpc = PathMPC(params, settings, course, fidelity="coupled")
    assert mpc.guidance.r_turn_m == pytest.approx(min_turn_radius(params, settings.alpha_max_deg, "coupled")
                                                  * settings.turn_margin)
    assert mpc.guidance.r_turn_m < 0.75 * PathMPC(params, settings, course).guidance.r_turn_m


def test_cli_fidelity_is_recorded_and_a_bad_one_refused(tmp_path):
    out = tmp_path / "run"
    proc = run_module("kbctrl.mpc", "--waypoints", str(PATHS / "close.yaml"), "--fidelity", "coupled",
                      "--out", str(out), "--json", str(tmp_path / "summary.json"))
    assert proc.returncode == 0, proc.stderr
    assert "coupled fidelity" in proc.stdout
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["fidelity"] == data["plant_fidelity"] == "coupled" and data["finished"] is True
    bad = tmp_path / "bad"
    proc = run_module("kbctrl.mpc", "--waypoints", str(PATHS / "close.yaml"), "--fidelity", "exact",
                      "--out", str(bad), "--json", str(tmp_path / "bad.json"))
    assert_user_error(proc, "--fidelity", "exact")
    assert not bad.exists() and not (tmp_path / "bad.json").exists()


def test_cli_set_replaces_any_setting_and_refuses_a_bad_one(tmp_path):
    runs = {}
    for tag, extra in (("set", ["--set", "horizon=22", "--set", "plan_speed_m_s=0.16"]), ("shipped", [])):
        proc = run_module("kbctrl.mpc", "--waypoints", "close", *extra, "--t-max", "2", "--out", str(tmp_path / tag),
                          "--json", str(tmp_path / f"{tag}.json"), "--quiet")
        assert proc.returncode == 0, proc.stderr
        runs[tag] = json.loads((tmp_path / f"{tag}.json").read_text())
    # (22 stages, above the 20 the yaw reversal asks for at 0.16 m/s, 1.9 Hz: horizon_yaw_reversals)
    assert runs["set"]["horizon"] == 22 and runs["shipped"]["horizon"] == 25
    # the plan at 0.16 m/s takes longer than the shipped 0.20 m/s one, by up to 0.20 / 0.16 (backing is as fast)
    ratio = runs["set"]["planned_time_s"] / runs["shipped"]["planned_time_s"]
    assert 1.05 < ratio <= 0.20 / 0.16 + 1e-9, ratio
    for args, fragments in ((["--set", "horizon"], ("--set 'horizon'", "KEY=VALUE")),
                            (["--set", "horizon=15", "--set", "horizon=16"], ("--set horizon", "twice")),
                            (["--set", "qp_solver=osqp", "--qp", "hpipm"], ("qp_solver", "contradicts")),
                            (["--set", "horizon_s=10"], ("unknown key 'horizon_s'",)),
                            (["--set", "plan_speed_m_s=fast"], ("'plan_speed_m_s'", "expected a number"))):
        bad = tmp_path / "bad"
        proc = run_module("kbctrl.mpc", "--waypoints", "close", *args, "--out", str(bad),
                          "--json", str(tmp_path / "bad.json"))
        assert_user_error(proc, *fragments)
        assert not bad.exists() and not (tmp_path / "bad.json").exists()


def test_the_shipped_mpc_yaml_sets_every_setting_at_its_default(tmp_path):
    """mpc.yaml documents every setting (MPCSettings' docstring sends readers there), each at the
    value the code takes without it: a user's file that leaves a key out gets the shipped behaviour."""
    import dataclasses

    import yaml

    from kbctrl.mpc.nmpc import MPCSettings
    shipped = yaml.safe_load((REPO / "configs" / "mpc.yaml").read_text())
    defaults = MPCSettings()
    assert set(shipped) == {f.name for f in dataclasses.fields(MPCSettings)}
    assert {k: v for k, v in shipped.items() if getattr(defaults, k) != v} == {}
    partial = tmp_path / "mine.yaml"
    partial.write_text("horizon: 20\n")
    assert load_mpc_settings(partial) == dataclasses.replace(load_mpc_settings(), horizon=20)


@pytest.mark.parametrize("text, fragment", [
    ("rti_step_damping: -0.1\n", "'rti_step_damping'"),
    ("rti_step_damping: fast\n", "'rti_step_damping'"),
    ("horizon_s: 10\n", "unknown key 'horizon_s'"),
    ("solver: magic\n", "'solver'"),
    ("preparation_iterations: -1\n", "'preparation_iterations'"),
    ("preparation_iterations: 1.5\n", "'preparation_iterations'"),
    ("preparation_iterations: many\n", "'preparation_iterations': expected a number of iterations or auto"),
    ("plan_abort_stages: -2\n", "'plan_abort_stages': expected a value >= 0"),
    ("plan_abort_stages: 2.5\n", "'plan_abort_stages': expected a whole number"),
    ("hpipm_mode: fastest\n", "'hpipm_mode': expected one of speed_abs, speed, balance, robust"),
    ("hpipm_eps: 0\n", "'hpipm_eps'"),
    ("hpipm_preparation_eps: -1e-4\n", "'hpipm_preparation_eps'"),
    ("waypoint_final_gate: sometimes\n", "'waypoint_final_gate': expected true or false"),
    ("hpipm_hot_start: often\n", "'hpipm_hot_start': expected true or false"),
    ("hpipm_mode: speed_abs\n", "'hpipm_hot_start: true' needs an hpipm_mode that checks its residuals"),
])
def test_bad_mpc_settings_are_refused(tmp_path, text, fragment):
    from kbctrl.errors import ConfigError
    path = tmp_path / "mpc.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=fragment) as err:
        load_mpc_settings(path)
    assert str(path) in str(err.value)


def test_shipped_wave_limits_fit_a_vessel_with_a_lower_f_max(params, tmp_path):
    # The shipped settings are the Knifebot's: on a vessel whose fin goes to 1.8 Hz they are cut to
    # it, each with a warning; a settings file of the user's that asks for more is refused.
    import dataclasses

    from kbctrl.errors import UserError
    from kbctrl.resources import shipped
    slow = dataclasses.replace(params, f_max_hz=1.8)
    with pytest.warns(UserWarning, match="the vessel.s") as seen:
        st = load_mpc_settings(params=slow)
    assert (st.f_min_hz, st.f_max_hz) == (-1.8, 1.8)
    assert any("f_min_hz" in str(w.message) for w in seen)
    assert any("plan_speed_m_s" in str(w.message) for w in seen)    # its top speed is 0.151 m/s
    own = tmp_path / "mpc.yaml"
    own.write_text(open(shipped("mpc.yaml")).read())
    with pytest.raises(UserError, match="exceed the vessel's f_max = 1.8 Hz"):
        load_mpc_settings(own, params=slow)
    with pytest.raises(UserError, match="exceed the vessel's f_max"):
        load_mpc_settings(params=slow, overrides={"f_max_hz": 3.0, "f_min_hz": -1.0})
    # and the default MPC steers it (a plan speed it cannot swim is cut too), from the command line
    # with one line per adapted setting
    cfg = tmp_path / "vessel.yaml"
    text = open(shipped("knifebot.yaml")).read()
    assert text.count("f_max:         {value: 3.0,") == 1
    cfg.write_text(text.replace("f_max:         {value: 3.0,", "f_max:         {value: 1.8,"))
    proc = run_module("kbctrl.mpc", "--waypoints", "close", "--config", str(cfg), "--quiet",
                      "--out", str(tmp_path / "run"), "--json", str(tmp_path / "s.json"))
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 3 and all(ln.startswith("warning: ") for ln in lines), proc.stderr
    assert json.loads((tmp_path / "s.json").read_text())["finished"]


def test_path_mpc_is_a_plain_simulator_controller(params, settings, runs):
    # The MPC carries its own waypoint progress: in Simulator.run, with nothing but a stop rule,
    # it finishes the course and reaches the waypoints when run_mission's controller did.
    from kbctrl.sim.simulator import Simulator
    course = load_course(PATHS / "uturn.yaml")
    mpc = PathMPC(params, settings, course)
    s0 = [*course.start_xy_m, course.start_psi_rad, 0.0, 0.0, 0.0]
    res = Simulator(params).run(s0, mpc, 400.0, stop=lambda t, s: mpc.finished)
    assert mpc.finished and len(mpc.reached_at_s) == course.n
    assert res.t_s[-1] < 400.0
    mission = runs("uturn")
    np.testing.assert_allclose(mpc.reached_at_s, mission.controller_reached_at_s, atol=1e-9)
    # run_mission prepares the first sample before the start (as kbctrl.link does); here the first
    # call prepared it itself, and the two runs are the same
    assert not mpc.logs[0].prepared and mission.log_prepared[0] and mission.start_preparation_s > 0
    np.testing.assert_allclose([lg.a_solver for lg in mpc.logs[:20]],
                               [lg for lg in mission.log_inputs[:20]], atol=1e-9)
    # ... and what it believed holds on the true path: each waypoint's circle was entered
    for (x, y), r in zip(course.waypoints_m, course.radii_m):
        assert np.min(np.hypot(res.states[:, 0] - x, res.states[:, 1] - y)) <= r


def test_gate_rule_counts_a_crossing_within_the_radius():
    from kbctrl.mpc.progress import WaypointProgress
    wp = np.array([[5.0, 0.0], [5.0, 5.0]])
    gate = WaypointProgress(wp, np.array([0.3, 0.3]), "gate", start_m=np.zeros(2))
    circle = WaypointProgress(wp, np.array([0.3, 0.3]), "circle", start_m=np.zeros(2))
    # 0.1 m abeam: inside the circle from (5 - sqrt(0.08), 0.1) on, level with the gate at x = 5
    for prog in (gate, circle):
        prog.update(0.0, [4.0, 0.1], 1.0, [4.8, 0.1])
    assert gate.active == 0 and circle.active == 1
    assert circle.reached_at_s[0] == pytest.approx((1.0 - np.sqrt(0.08)) / 0.8)
    gate.update(1.0, [4.8, 0.1], 2.0, [5.2, 0.1])
    assert gate.active == 1 and gate.reached_at_s[0] == pytest.approx(1.5)
    # 0.35 m abeam of the second: a miss by both rules
    for prog in (gate, circle):
        prog.update(2.0, [4.65, 4.0], 3.0, [4.65, 6.0])
    assert gate.active == 1 and circle.active == 1
    # a stretch that steps over a circle between samples still counts (entry interpolated)
    c = WaypointProgress(np.array([[1.0, 0.0]]), np.array([0.1]), "circle", start_m=np.zeros(2))
    c.update(0.0, [0.0, 0.05], 1.0, [2.0, 0.05])
    assert c.finished and c.reached_at_s[0] == pytest.approx((1.0 - np.sqrt(0.1 ** 2 - 0.05 ** 2)) / 2.0)


def test_planned_guidance_backs_the_coupled_vessel_astern(params, settings):
    # The directionally unstable vessel, told to back along arcs too (plan_reverse: true; auto
    # backs it along straights only), swimming backwards along its straight plan: finished, no
    # replan. Planned at 0.14 m/s forwards, where backing the 4 m straight is the fastest plan.
    res = run_mission(params, load_course("astern"),
                      settings.replace(guidance="plan", plan_reverse=True, plan_speed_m_s=0.14), fidelity="coupled")
    assert res.summary()["plan_events"][0]["reverse_length_m"] == pytest.approx(4.0, abs=0.05)
    s = res.summary()
    assert s["finished"] and s["replans"] == 0 and s["solver_failures"] == 0
    assert s["time_s"] < 1.1 * s["planned_time_s"] + 5.0
    assert np.mean(res.log_inputs[10:, 0] < 0) > 0.95


def test_auto_reversing_follows_whether_the_fin_steers_astern(params, settings):
    from kbctrl.plan.turning import steers_astern
    # paper: the fin's own moment and the steady turn astern agree; coupled: the Munk mode reverses the turn
    assert steers_astern(params, settings.f_min_hz, settings.alpha_max_deg, "paper")
    assert not steers_astern(params, settings.f_min_hz, settings.alpha_max_deg, "coupled")
    assert not steers_astern(params, 0.0, settings.alpha_max_deg, "paper")      # no reversed wave at all
    course = load_course("astern")
    auto = settings.replace(guidance="plan", plan_reverse="auto")
    # auto: the paper vessel backs along arcs; the coupled one backs along straights only
    paper, coupled = PathMPC(params, auto, course).guidance, PathMPC(params, auto, course, fidelity="coupled").guidance
    assert paper.settings.reverse and paper.limits.reverse_arcs
    assert coupled.settings.reverse and not coupled.limits.reverse_arcs
    told = PathMPC(params, auto.replace(plan_reverse=True), course, fidelity="coupled").guidance
    assert told.settings.reverse and told.limits.reverse_arcs
    assert not PathMPC(params, auto.replace(plan_reverse=False), course).guidance.settings.reverse
    assert not PathMPC(params, auto.replace(f_min_hz=0.0), course).guidance.settings.reverse
    with pytest.raises(ConfigError, match="'plan_reverse': expected true or false or auto, got 'sometimes'"):
        load_mpc_settings(params=params, overrides={"plan_reverse": "sometimes"})


def _yaw_rate_history(params, fidelity, f_hz, x_br, alpha, t_end_s=40.0):
    from kbctrl.sim.simulator import Simulator
    from kbctrl.sim.steady import steady_state
    sim = Simulator(params, fidelity)
    u_back = steady_state(params, (f_hz, 0.0, 0.0), fidelity).u
    a = np.array([f_hz, x_br, alpha])
    sim.reset(a)
    return sim.advance(np.array([0.0, 0.0, 0.0, u_back, 0.0, 0.0]), a, int(round(t_end_s / sim.dt_s)))[:, 5]


def test_the_astern_breaking_point_is_where_the_fins_first_yaw_is_its_last(params, settings):
    from kbctrl.model.fin import alpha_max
    from kbctrl.plan.turning import astern_breaking_point, astern_rays
    f, amax = settings.f_min_hz, settings.alpha_max_deg
    nominal = settings.x_br_nominal_m
    # paper: the fin steers astern at every ray, so the MPC backs at its nominal breaking point
    assert all(ok for _, ok in astern_rays(params, f, amax, "paper"))
    assert astern_breaking_point(params, f, amax, nominal, "paper") == nominal
    assert astern_rays(params, 0.5, amax, "paper") == ()        # no reversed wave: nothing to back at
    # coupled: at the short trailing segments the turn astern reverses; the breaking point chosen
    # is the middle of the rays where it does not
    rays = astern_rays(params, f, amax, "coupled")
    steering = [x for x, ok in rays if ok]
    assert steering and len(steering) < len(rays)
    x_astern = astern_breaking_point(params, f, amax, nominal, "coupled")
    assert min(steering) < x_astern < max(steering)
    assert x_astern == pytest.approx(np.median(steering))
    # Checked by integrating the vessel from straight backing: at the nominal breaking point the
    # yaw rate starts the fin's way and ends the other; at the astern one it keeps its sign.
    for x_br, keeps in ((nominal, False), (x_astern, True)):
        alpha = 0.5 * min(float(alpha_max(x_br, params)), math.radians(amax))
        r = _yaw_rate_history(params, "coupled", f, x_br, alpha)
        first = np.sign(r[np.argmax(np.abs(r) > 1e-4)])
        assert (np.sign(r[-1]) == first) == keeps, x_br


def test_the_cost_draws_the_breaking_point_astern_on_backing_stages(params, settings):
    from kbctrl.mpc import guidance as G
    from kbctrl.mpc.nmpc import build_ocp
    st = settings
    for fidelity in ("paper", "coupled"):
        ocp = build_ocp(st, params, fidelity)
        x_astern = st.x_br_astern(params, fidelity)
        assert ocp.x_br_astern_m == x_astern
        stage = np.zeros(G.N_STAGE_PARAMS)
        stage[[G.TX, G.M_LOS, G.U_SCALE, G.LOOK]] = [1.0, 1.0, 1.0, 2.5]
        z = np.array([0.0, 0.0, 0.0, 0.14, 0.0, 0.0, 1.7, 0.1, 0.0])
        x_br = 0.1
        for direction, ref in ((1.0, st.x_br_nominal_m), (-1.0, x_astern)):
            stage[G.DIR] = direction
            res = np.asarray(ocp.stage_residual(z, np.array([1.7, x_br, 0.0]), stage, np.zeros(2))).ravel()
            res0 = np.asarray(ocp.stage_residual(z, np.array([1.7, ref, 0.0]), stage, np.zeros(2))).ravel()
            # only the x_br terms differ: its regularisation by sqrt(w) (x_br - ref), its rate's
            # by sqrt(w_rate) (x_br - ref) / dt
            diff = np.abs(res - res0)
            w = st.w_x_br if fidelity == "paper" else st.w_x_br_reverse
            expected = sorted([math.sqrt(w) * abs(x_br - ref), math.sqrt(st.w_rate_x_br) * abs(x_br - ref) / st.dt_s])
            assert np.count_nonzero(diff > 1e-12) == 2
            assert np.sort(diff[diff > 1e-12]) == pytest.approx(expected, rel=1e-9)
    fixed = load_mpc_settings(params=params, overrides={"x_br_reverse_m": 0.2})
    assert fixed.x_br_astern(params, "coupled") == 0.2
    with pytest.raises(ConfigError, match="'x_br_reverse_m': expected a breaking point in m or auto, got 'aft'"):
        load_mpc_settings(params=params, overrides={"x_br_reverse_m": "aft"})
    with pytest.raises(ConfigError, match="'x_br_reverse_m'"):
        load_mpc_settings(params=params, overrides={"x_br_reverse_m": -0.1})
    with pytest.raises(Exception, match="'x_br_reverse_m' \\(0.9\\) exceeds L_fin"):
        load_mpc_settings(params=params, overrides={"x_br_reverse_m": 0.9})


@pytest.mark.parametrize("fidelity", ["paper", "coupled"])
def test_the_qp_built_stage_by_stage_is_the_whole_nlps_gauss_newton_qp(params, settings, fidelity):
    # qp_data maps one stage's Function over the horizon and gathers the nonzeros; here the
    # same QP by differentiating the whole NLP at once (the IPOPT reference's symbols): the
    # constraints' Jacobian, the cost's gradient (J = 0.5 |R|^2 + w_slack sum(sl), so
    # Jr^T R + w_slack on the slacks) and Jr^T Jr plus the regularisation, at random points.
    import casadi as ca

    from kbctrl.mpc import guidance as G
    from kbctrl.mpc.nmpc import NX, NZ, _csc, build_ocp
    o = build_ocp(settings, params, fidelity)
    w, P = o.nlp["x"], o.nlp["p"]
    SP = ca.reshape(P[NZ:NZ + G.N_STAGE_PARAMS * (o.N + 1)], G.N_STAGE_PARAMS, o.N + 1)
    c = P[P.numel() - 2:]
    R = ca.vertcat(*[o.stage_residual(w[o.iz[k].tolist()], w[(o.ia[k] if k < o.N else o.iz[k][NX:]).tolist()],
                                      SP[:, k], c) for k in range(o.N + 1)])
    Jr = ca.jacobian(R, w)
    whole = ca.Function("whole", [w, P], [ca.densify(ca.mtimes(Jr.T, Jr)), ca.gradient(o.nlp["f"], w),
                                          ca.densify(ca.jacobian(ca.vertcat(o.nlp["g"], w[o.bound_idx.tolist()]), w)),
                                          o.nlp["g"]])
    rng = np.random.default_rng(7)
    stage = np.zeros((o.N + 1, G.N_STAGE_PARAMS))
    stage[:, [G.TX, G.M_LOS, G.U_SCALE, G.LOOK, G.DIR, G.W_CTE]] = [0.6, 1.0, 1.0, 2.5, 1.0, 1.0]
    stage[:, G.TY] = 0.8
    stage[o.N // 2:, G.DIR] = -1.0
    for _ in range(3):
        wv = rng.normal(0.0, 0.3, o.nw)
        for ia in o.ia:
            wv[ia] = [rng.uniform(-2, 3), rng.uniform(0, 0.3), rng.uniform(-1, 1)]
        Pv = o.parameters(rng.normal(0.0, 0.3, NZ), stage, current=rng.normal(0.0, 0.05, 2))
        Hx, q, Ax, g = (np.ravel(v) for v in o.qp_data(wv, Pv))
        H_ref, q_ref, A_ref, g_ref = (np.asarray(v) for v in whole(wv, Pv))
        H, A = _csc(o.H_sp, o.nw, o.nw), _csc(o.A_sp, A_ref.shape[0], o.nw)
        H.data, A.data = Hx, Ax
        H_ref = np.triu(H_ref) + np.diag(o._regularisation())
        scale = np.abs(H_ref).max()
        np.testing.assert_allclose(H.toarray(), H_ref, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(q, q_ref.ravel(), rtol=0, atol=1e-12 * np.abs(q_ref).max())
        np.testing.assert_allclose(A.toarray(), A_ref, rtol=0, atol=1e-12 * np.abs(A_ref).max())
        np.testing.assert_allclose(g, g_ref.ravel(), rtol=0, atol=1e-13)
    # and the patterns hold every entry the whole NLP's derivatives can make nonzero
    assert set(zip(*ca.triu(ca.mtimes(Jr.T, Jr)).sparsity().get_triplet())) <= set(zip(*o.H_sp.get_triplet()))
    assert set(zip(*ca.jacobian(ca.vertcat(o.nlp["g"], w[o.bound_idx.tolist()]), w).sparsity().get_triplet())) \
        <= set(zip(*o.A_sp.get_triplet()))


def test_feedback_on_a_prepared_qp_equals_the_whole_iteration(params, settings):
    # The preparation linearises with a placeholder initial state; the feedback embeds the
    # measured one in the initial-value rows alone. Two fresh solvers, one prepared at the
    # predicted state and fed back the measured one, one given the measured state from the
    # start, solve the same QP.
    st = settings.replace(osqp_eps=1e-8, osqp_max_iter=20000, guidance="los")
    mpc = PathMPC(params, st, load_course(PATHS / "square.yaml"))
    s_pred = np.array([5.0, 0.4, math.radians(-10), 0.14, 0.0, 0.0])
    s_meas = s_pred + np.array([0.05, -0.03, math.radians(3), 0.01, 0.005, 0.01])
    mpc.a_prev = np.array([1.7, 0.04, 0.05])
    w = mpc._initial_plan(s_pred)
    o = mpc.ocp
    xy = np.array([w[iz[:2]] for iz in o.iz])
    stage = mpc.guidance.stage_params(xy, s_pred[:2], s_pred[2])
    P_pred = o.parameters(np.r_[s_pred, mpc.a_prev], stage)
    P_meas = o.parameters(np.r_[s_meas, mpc.a_prev], stage)
    split = RTISolver(o)
    split.prepare(w, P_pred)
    w_split, info_split = split.feedback(np.r_[s_meas, mpc.a_prev], P_pred)
    w_whole, info_whole = RTISolver(o).iterate(w, P_meas)
    assert info_split.ok and info_whole.ok
    np.testing.assert_allclose(w_split, w_whole, atol=1e-6)
    np.testing.assert_allclose(w_split[o.iz[0][:6]], s_meas, atol=1e-7)   # the measurement is embedded
    with pytest.raises(RuntimeError, match="feedback before any preparation"):
        split.feedback(np.r_[s_meas, mpc.a_prev], P_pred)


def test_preparation_iterations_converge_on_the_predicted_state(params, settings):
    # The advanced-step preparation iterates on the problem of the predicted state; iterated far
    # enough it reaches the NLP's solution there (IPOPT's, at the same state and warm start), and
    # the QP it leaves prepared is linearised at that point.
    o, w, P, w_ip = _square_nlp(params, settings)
    rti = RTISolver(o)
    rti.prepare(w, P)
    w_adv = rti.advance(w, P, 40)
    assert float(o.cost(w_adv, P)) == pytest.approx(float(o.cost(w_ip, P)), rel=1e-4)
    np.testing.assert_allclose(w_adv[o.ia[0]], w_ip[o.ia[0]], atol=1e-3)
    # the feedback on the measured state equal to the predicted one moves it no further
    w_fb, info = rti.feedback(P[:o.iz[0].size], P)
    assert info.ok
    np.testing.assert_allclose(w_fb[o.ia[0]], w_adv[o.ia[0]], atol=1e-4)


@pytest.mark.parametrize("feedback, guidance, iterations, most", [
    ("qp", "los", 2, 2), ("sensitivity", "los", 2, 2),
    ("sensitivity", "los", "auto", 2), ("sensitivity", "plan", "auto", 1)])
def test_preparation_iterations_run_in_the_preparation_phase_alone(params, settings, feedback, guidance, iterations,
                                                                   most):
    # The feedback phase is one QP whatever preparation_iterations says; the preparation
    # iterates only after a feedback step of at least sqp_step_tol rate limits, its QPs solved to
    # HPIPM's hpipm_preparation_eps, the feedback's to hpipm_eps; up to the setting's number of
    # them (auto: 2 with the LOS guidance, 1 with the planned path), and some sample makes them all.
    st = settings.replace(guidance=guidance, preparation_iterations=iterations, sqp_step_tol=0.1, cost_gap_every=0,
                          hpipm_preparation_eps=3e-4, rti_feedback=feedback)
    assert st.advance_iterations == most
    mpc = PathMPC(params, st, load_course(PATHS / "uturn.yaml"))
    # the sensitivity feedback's preparation ends with the QP solved at the predicted state (to hpipm_eps)
    predict = int(feedback == "sensitivity")
    calls = {"start": 0, "feedback": 0, "prepare": 0}
    tolerances: dict[str, set] = {"start": set(), "feedback": set(), "prepare": set()}
    phase = {"now": "feedback"}
    inner = mpc.solver._embed_and_solve
    backend = mpc.solver._backend

    def counted(*a, **k):
        calls[phase["now"]] += 1
        tolerances[phase["now"]].add(backend._tol)
        return inner(*a, **k)
    mpc.solver._embed_and_solve = counted
    s = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    big = deepest = 0
    for k in range(30):
        phase["now"] = "feedback" if k else "start"
        before = calls["feedback"]
        a = mpc.feedback(k * st.dt_s, s)
        if mpc.logs[-1].prepared:   # (the first sample, with nothing prepared, prepares in its feedback)
            # one QP, or none where the predictor holds
            assert calls["feedback"] - before == (1 if mpc.logs[-1].status != "sensitivity" else 0)
        phase["now"] = "prepare"
        before = calls["prepare"]
        mpc.prepare()   # which first takes how far the feedback's QP moved the plan (last_step)
        big += mpc.last_step >= st.sqp_step_tol
        n = calls["prepare"] - before - predict
        assert n <= most and (n == 0) == (mpc.last_step < st.sqp_step_tol)
        deepest = max(deepest, n)
        s = np.asarray(mpc.w[mpc.ocp.iz[0]][:6])   # the plant is the model: the prediction comes true
        assert np.all(np.isfinite(a))
    assert 0 < big < 30   # both branches were exercised
    assert deepest == most
    if isinstance(backend, HPIPMBackend):
        assert tolerances["feedback"] <= {1e-6} and tolerances["prepare"] == ({3e-4, 1e-6} if predict else {3e-4})


def test_the_step_is_measured_over_the_first_sqp_step_stages(params, settings):
    # By hand: a plan that moves one input by 3 rate limits at stage 7 alone. Over the whole horizon
    # (0) or 8 stages the step is 3; over the first 7 stages (0..6) it is 0; one rate limit of x_br
    # at stage 0 is then the step, over any number of stages.
    from kbctrl.mpc.nmpc import input_step
    for stages, expected in ((0, 3.0), (8, 3.0), (7, 0.0), (1, 0.0)):
        ocp = build_ocp(settings.replace(sqp_step_stages=stages), params)
        w_bar = np.zeros(ocp.nw)
        w = w_bar.copy()
        w[ocp.ia[7][2]] = 3.0 * settings.rates[2]
        assert input_step(ocp, w, w_bar) == pytest.approx(expected)
        w[ocp.ia[0][1]] = -settings.rates[1]
        assert input_step(ocp, w, w_bar) == pytest.approx(max(expected, 1.0))
    with pytest.raises(UserError, match="sqp_step_stages"):
        load_mpc_settings(params=params, overrides={"sqp_step_stages": -1})


@pytest.mark.parametrize("budget", [4, 0])
def test_the_preparation_budget_bounds_a_samples_interior_point_iterations(params, settings, budget):
    # preparation_budget_iterations: the advanced-step preparation makes its first QP, and a further
    # one only while the sample's iterations so far (its feedback's first) are under the budget. With
    # no budget (0), some sample makes a second QP past that count: the budget is what stops them.
    st = settings.replace(guidance="los", preparation_iterations=2, sqp_step_tol=0.1, cost_gap_every=0,
                          preparation_budget_iterations=budget, rti_feedback="qp")
    mpc = PathMPC(params, st, load_course(PATHS / "uturn.yaml"))
    solves: list[int] = []
    inner = mpc.solver._embed_and_solve

    def counted(*a, **k):
        w, info = inner(*a, **k)
        solves.append(info.iterations)
        return w, info
    mpc.solver._embed_and_solve = counted
    s = np.zeros(6)
    past = 0   # second QPs made with the sample's count already at 4 or more
    advanced = 0
    for k in range(200):
        mpc.feedback(k * st.dt_s, s)
        spent = mpc.logs[-1].iterations
        solves.clear()
        mpc.prepare()
        advanced += len(solves) > 0
        for j in range(1, len(solves)):
            past += spent + sum(solves[:j]) >= 4
        s = np.asarray(mpc.w[mpc.ocp.iz[0]][:6])   # the plant is the model
    assert advanced >= 5
    assert (past == 0) if budget else (past > 0)


@pytest.mark.parametrize("reprepare", [True, False])
def test_a_sample_prepared_for_another_waypoint_is_redone_as_one_qp(params, settings, reprepare):
    # Where the waypoint changed since the preparation, the feedback prepares that sample again for
    # the new one, and solves one QP: the preparation before it already made the advanced-step
    # iterations (only the first sample, prepared by none, makes them in its feedback). With
    # feedback_reprepare false it solves the QP prepared for the old waypoint instead.
    st = settings.replace(preparation_iterations=2, sqp_step_tol=0.0, cost_gap_every=0,
                          feedback_reprepare=reprepare, rti_feedback="qp")
    course = Course.from_waypoints([(1.0, 0.0), (2.0, 0.6), (3.0, 0.0)], acceptance_radius_m=0.3)
    mpc = PathMPC(params, st, course)
    calls = {"n": 0}
    inner = mpc.solver._embed_and_solve

    def counted(*a, **k):
        calls["n"] += 1
        return inner(*a, **k)
    mpc.solver._embed_and_solve = counted
    s = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    redone = 0
    actives = []
    for k in range(400):
        before = calls["n"]
        active = mpc.active
        mpc.feedback(k * st.dt_s, s)
        if k > 0:
            actives.append((active, mpc.active))
        if k == 0:
            assert calls["n"] - before == 3   # the start: two advanced-step QPs, then the feedback's
        else:
            assert calls["n"] - before == 1
            redone += not mpc.logs[-1].prepared
            if not mpc.logs[-1].prepared:
                assert mpc.active != active
        if mpc.finished:
            break
        mpc.prepare()
        s = np.asarray(mpc.w[mpc.ocp.iz[0]][:6])   # the plant is the model
    changes = sum(before != after for before, after in actives)
    assert mpc.finished and changes >= 2
    assert redone == (changes if reprepare else 0)


def test_phases_are_timed_and_a_budget_overrun_applies_the_shifted_plan(params, settings):
    course = load_course(PATHS / "uturn.yaml")
    res = run_mission(params, course, settings, t_max_s=30.0)
    s = res.summary()
    np.testing.assert_allclose(res.log_solve_s[:-1], res.log_feedback_s[:-1] + res.log_preparation_s[:-1])
    assert s["budget_overruns"] == 0 and s["feedback_ms"]["median"] > 0 and s["preparation_ms"]["median"] > 0
    # The first sample's QP is prepared before the start (timed apart): only waypoint changes lack one.
    assert s["start_preparation_ms"] > 0 and res.log_prepared[0]
    assert 0 <= s["unprepared_steps"] <= course.n
    # A budget no solve can meet: every step overruns, the shifted plan's input is applied, nothing stalls.
    for iterations in (0, 2):
        tight = settings.replace(budget_ms=1e-6, preparation_iterations=iterations, sqp_step_tol=0.0)
        mpc = PathMPC(params, tight, course)
        res = run_mission(params, course, tight, t_max_s=30.0, mpc=mpc)
        s = res.summary()
        assert s["n_steps"] == 75 and s["budget_overruns"] == s["n_steps"] == mpc.budget_overruns
        assert s["solver_failures"] == 0
        check_logged_inputs(res, tight, params)
        held = np.tile(mpc.logs[0].a_prev, (75, 1))
        if iterations == 0:
            # The shifted plan of a plan that never moved is the initial input held.
            np.testing.assert_allclose(res.log_inputs, held)
        else:
            # The preparation's own iterations still move the plan whose input an overrun applies.
            assert np.max(np.abs(res.log_inputs - held)) > 0.1


def test_f_steps_quantise_the_applied_wave_and_the_course_is_still_finished(params, settings):
    st = settings.replace(f_step_hz=0.5)
    res = run_mission(params, load_course(PATHS / "uturn.yaml"), st)
    assert res.summary()["finished"]
    f = res.log_inputs[:, 0]
    np.testing.assert_allclose(f / 0.5, np.round(f / 0.5), atol=1e-12)
    assert len(np.unique(np.round(f, 6))) >= 3          # it does move between steps
    check_logged_inputs(res, st, params)


@pytest.mark.parametrize("qp", ["daqp", "osqp"])
def test_another_qp_solver_steers_the_same_course_inside_its_bounds(params, settings, runs, qp):
    if qp == "daqp":
        pytest.importorskip("daqp")
    assert settings.qp_solver == "hpipm"
    st = settings.replace(qp_solver=qp)
    res = run_mission(params, load_course(PATHS / "uturn.yaml"), st)
    s = res.summary()
    assert s["finished"] and s["solver_failures"] == 0 and s["qp_blasfeo"] is None
    # An active-set solution meets the hard bounds to round-off with no back-off; OSQP's, which
    # stops at its tolerance, meets them because its QP's bounds are drawn in.
    assert s["max_constraint_violation"] <= 1e-7
    check_logged_inputs(res, st, params)
    # The same course as with HPIPM (the default), to within a few samples.
    assert s["time_s"] == pytest.approx(runs("uturn").summary()["time_s"], abs=4 * settings.dt_s)


def test_osqp_solves_a_qp_whose_input_bounds_are_drawn_in(params, settings):
    from kbctrl.mpc.nmpc import NS, NU, NZ, build_ocp
    settings = settings.replace(qp_solver="osqp")
    o = build_ocp(settings, params)
    backed, plain = RTISolver(o), RTISolver(build_ocp(settings.replace(qp_backoff=0.0), params))
    delta = np.maximum(settings.qp_backoff * settings.rates, 2 * settings.osqp_eps)
    assert settings.qp_backoff > 0
    for k in (0, o.N - 1):
        rows = NZ + k * (NZ + NU + NS) + NZ + np.arange(NU)    # stage k's rate rows
        np.testing.assert_allclose(backed.lb_all[rows], -settings.rates + delta)
        np.testing.assert_allclose(backed.ub_all[rows], settings.rates - delta)
    changed = np.flatnonzero(backed.lb_all != plain.lb_all)
    assert len(changed) == 2 * NU * o.N                         # the rate rows and the input bounds, nothing else
    # An exact solver gets the true bounds.
    assert RTISolver(build_ocp(settings.replace(qp_solver="hpipm"), params)).backoff == 0.0


def test_sensitivity_feedback_is_the_qp_s_solution_near_the_prediction(params, settings):
    # rti_feedback: sensitivity. The QP is linear-quadratic in the initial state, so while its active
    # set holds the tangential predictor is its solution: two methods, one answer. Moved further
    # (an active set that changes), the predictor is refused and the feedback solves the QP. Both at a
    # tolerance far below the 1e-6 compared: at the shipped 1e-6 a hot-started QP stops just inside
    # it and the two differ by up to 1.1e-6 (3e-8 cold, 1.5e-8 hot at 1e-9).
    # The state at 40 s has a weakly active row (on its bound, multiplier ~1e-12): the barrier's
    # tangent lets it leave the bound, by 1.3e-5 at scale 0.1 below, so the predictor is refused there
    # (the QP keeps the row on its bound); at scale 0.003 it stays within the 1e-6 allowed.
    st = settings.replace(rti_feedback="sensitivity", cost_gap_every=0, hpipm_eps=1e-9)
    course = load_course("uturn")
    mpc = PathMPC(params, st, course)
    run_mission(params, course, st, mpc=mpc, t_max_s=40.0)
    sol, ia = mpc.solver, mpc.ocp.ia[0]
    s_pred = mpc.w[mpc.ocp.iz[0]][:6]
    prepared, P = sol._prepared, mpc._prepared[0]

    def compare(z):
        # the predictor, then the QP solved at z; then the preparation as it was (the QP solved at the
        # prediction again: the predictor is a solve on the factorisation of the last solve)
        w_pred = sol._predicted(z)
        w_qp, info = sol._embed_and_solve(z)
        sol._prepared = prepared
        sol.predict(P)
        assert info.ok
        return w_pred, w_qp
    for scale, holds in ((0.003, True), (1.0, False)):
        z = np.concatenate([s_pred + scale * np.array([0.03, -0.02, 0.01, 0.002, 0.0, 0.0]), mpc.a_prev])
        w_pred, w_qp = compare(z)
        if holds:
            assert w_pred is not None
            np.testing.assert_allclose(w_pred[ia], w_qp[ia], atol=1e-6)
        else:
            assert w_pred is None
    # The previous input is part of the initial state: the predictor follows a change of it too.
    z = np.concatenate([s_pred + 0.003 * np.array([0.03, -0.02, 0.01, 0.002, 0.0, 0.0]),
                        mpc.a_prev + np.array([1e-4, -2e-5, 1e-5])])
    w_pred, w_qp = compare(z)
    assert w_pred is not None
    np.testing.assert_allclose(w_pred[ia], w_qp[ia], atol=1e-6)
    # Moved at random by up to a few centimetres and degrees: where the predictor is taken (its rows
    # and its active rows' multipliers checked), it is the QP's first input; where not, it is refused.
    rng = np.random.default_rng(0)
    taken = 0
    for _ in range(40):
        dz = rng.normal(size=6) * np.array([0.03, 0.03, 0.03, 0.005, 0.005, 0.005])
        z = np.concatenate([s_pred + dz, mpc.a_prev])
        w_pred, w_qp = compare(z)
        if w_pred is not None:
            taken += 1
            np.testing.assert_allclose(w_pred[ia], w_qp[ia], atol=2e-3 * st.rates.min())
    assert 0 < taken < 40


def test_the_default_feedback_is_the_tangential_predictor_and_steers_a_course_as_the_qp_does(params, settings,
                                                                                             runs):
    # The shipped rti_feedback is auto: the sensitivity feedback, HPIPM's driver being there.
    assert settings.rti_feedback == "auto"
    s = runs("uturn").summary()
    ref = run_mission(params, load_course(PATHS / "uturn.yaml"), settings.replace(rti_feedback="qp")).summary()
    assert s["finished"] and s["solver_failures"] == 0 and s["rti_feedback"] == "sensitivity"
    assert s["max_constraint_violation"] <= 1e-4 and s["applied_constraint_violation"] <= TOL
    # in still water the plant is the model: nearly every feedback is the predictor's, and the run the QP's
    assert s["sensitivity_feedbacks"] >= 0.95 * s["n_steps"]
    assert ref["sensitivity_feedbacks"] == 0 and ref["rti_feedback"] == "qp"
    assert s["time_s"] == pytest.approx(ref["time_s"], rel=0.01)
    # a feedback that never re-prepares: no sample is unprepared, the first prepared before the start
    # (the QP re-prepares at each waypoint reached since its preparation)
    assert s["unprepared_steps"] == 0 and ref["unprepared_steps"] > 0


def test_auto_feedback_is_the_sensitivity_one_only_where_it_can_run(params, settings, monkeypatch):
    assert settings.for_model(params).rti_feedback == "sensitivity"
    for other in ({"qp_solver": "osqp"}, {"sqp_iterations": 2}, {"rti_feedback": "qp"}):
        assert settings.replace(**other).for_model(params).rti_feedback == "qp"
        assert load_mpc_settings(params=params, overrides=other).for_model(params).feedback() == "qp"
    assert settings.replace(rti_feedback="sensitivity").feedback() == "sensitivity"
    # without HPIPM's direct driver (no C compiler), auto gives way to the QP
    monkeypatch.setattr("kbctrl.mpc.nmpc.hpipm_direct", lambda: False)
    assert settings.for_model(params).rti_feedback == "qp"


def test_sensitivity_feedback_needs_hpipm_and_one_iteration(params):
    for bad in ({"qp_solver": "osqp"}, {"sqp_iterations": 2}):
        with pytest.raises(ConfigError, match="'rti_feedback: sensitivity' needs qp_solver hpipm"):
            load_mpc_settings(params=params, overrides={"rti_feedback": "sensitivity", **bad})


def test_the_cost_gap_s_nlps_are_solved_after_the_steps_not_between_them(params, settings, monkeypatch):
    """rti_cost_gap's IPOPT solves run when the figures are asked for, after the loop: none while
    the steps run (and are timed), then one per sample."""
    import kbctrl.mpc.nmpc as N

    calls, seen_at_steps = [0], []
    solve, feedback = N.IpoptSolver.solve, N.PathMPC.feedback

    def counted(self, w_bar, P):
        calls[0] += 1
        return solve(self, w_bar, P)

    def step(self, t, s):
        seen_at_steps.append(calls[0])
        return feedback(self, t, s)

    monkeypatch.setattr(N.IpoptSolver, "solve", counted)
    monkeypatch.setattr(N.PathMPC, "feedback", step)
    st = settings.replace(cost_gap_every=25)
    res = run_mission(params, load_course("tank_uturn"), st, t_max_s=40.0)
    n = res.summary()["n_steps"]
    assert len(seen_at_steps) == n and max(seen_at_steps) == 0
    assert calls[0] == -(-n // 25) >= 4
    gap = res.summary()["rti_cost_gap"]
    assert gap["samples"] >= 4 and gap["every_steps"] == 25
