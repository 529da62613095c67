"""Disturbances: current fields and input lag in the plant, the EKF, offset-free MPC, scenarios."""
import math

import numpy as np
import pytest

from kbctrl.campaign.scenario import Scenario, run_scenario
from kbctrl.errors import ConfigError
from kbctrl.sim.disturbance import CurrentField, Sensor
from kbctrl.sim.simulator import Schedule, Simulator

NOISE = {"position_m": 0.1, "heading_deg": 1.0, "yaw_rate_deg_s": 0.2}


def test_shear_layer_field():
    f = CurrentField((0.0, 0.0), (0.0, 0.1), normal_deg=90.0, offset_m=5.0, width_m=0.5)
    assert f.at(0.0, 5.0) == pytest.approx([0.0, 0.05])          # the layer's centre: the mean
    np.testing.assert_allclose(f.at(3.0, -10.0), [0.0, 0.0], atol=1e-12)  # far west: side a
    np.testing.assert_allclose(f.at(-3.0, 20.0), [0.0, 0.1], atol=1e-12)  # far east: side b
    assert CurrentField.uniform(0.02, -0.03).is_uniform and not f.is_uniform


@pytest.mark.parametrize("bad,fragment", [
    ({"kind": "vortex"}, "'kind'"),
    ({"kind": "uniform", "north": 0.1}, "missing key 'east'"),
    ({"kind": "shear", "a": [0, 0], "b": [0, 0.1], "normal_deg": 90, "offset_m": 0, "width_m": 0}, "width_m"),
    ({"kind": "shear", "a": [0], "b": [0, 0.1], "normal_deg": 90, "offset_m": 0, "width_m": 1}, "a"),
])
def test_bad_current_field(bad, fragment):
    with pytest.raises(ConfigError, match=fragment):
        CurrentField.from_dict(bad)


def test_field_path_equals_plain_path_for_a_uniform_current(params):
    # The extended plant (current evaluated per RK4 stage, input lag) reduces to the plain one
    # for a uniform current and a lag too short to matter.
    a = Schedule((0.0, 5.0), ((2.0, 0.04, 0.0), (2.0, 0.04, 0.4)))
    plain = Simulator(params, "paper", current=(0.03, 0.04)).run(np.zeros(6), a, 20.0)
    ext = Simulator(params, "paper", current=(0.03, 0.04), input_lag_s=(1e-9, 1e-9, 1e-9))
    assert ext.extended
    np.testing.assert_allclose(ext.run(np.zeros(6), a, 20.0).states, plain.states, atol=1e-12)


def test_vessel_drifts_with_the_local_current_of_a_shear_layer(params):
    field = CurrentField((0.0, 0.0), (0.08, 0.0), normal_deg=90.0, offset_m=0.0, width_m=0.3)
    sim = Simulator(params, "paper", current=field)
    for east, expected in [(-3.0, 0.0), (3.0, 0.08)]:
        res = sim.run(np.array([0.0, east, 0.0, 0, 0, 0]), Schedule.constant((0.0, 0.0, 0.0)), 400.0)
        psi, u, v = res.states[-1, 2:5]
        assert u * math.cos(psi) - v * math.sin(psi) == pytest.approx(expected, abs=3e-3)


def test_first_order_input_lag(params):
    tau = (1.0, 0.5, 2.0)
    sim = Simulator(params, input_lag_s=tau)
    sim.reset((0.0, 0.0, 0.0))
    res = sim.run(np.zeros(6), Schedule.constant((2.0, 0.1, 0.2)), 4.0)
    k = int(round(1.0 / sim.dt_s))  # the actual input after 1 s of a step command
    # exact discrete lag: a_k = a_cmd (1 - exp(-k dt / tau)), applied from the first step on
    for i, target in enumerate((2.0, 0.1, 0.2)):
        assert res.inputs[k - 1, i] == pytest.approx(target * -math.expm1(-k * sim.dt_s / tau[i]), rel=1e-9)
    # and the plant feels the lagged input: slower start than without lag
    fast = Simulator(params).run(np.zeros(6), Schedule.constant((2.0, 0.1, 0.2)), 4.0)
    assert res.states[-1, 3] < fast.states[-1, 3]
    assert res.energy_j[-1] < fast.energy_j[-1]  # the power follows the actual wave frequency


def test_sensor_noise_statistics():
    sensor = Sensor(0.1, 1.0, 0.2, np.random.default_rng(3))
    s = np.array([1.0, 2.0, 0.5, 0.1, 0.0, 0.02])
    ys = np.array([sensor.measure(s) for _ in range(4000)])
    np.testing.assert_allclose(ys.mean(axis=0), [1.0, 2.0, 0.5, 0.02], atol=0.01)
    np.testing.assert_allclose(ys.std(axis=0), sensor.sigma, rtol=0.05)


def cross_current(estimator, seed, east=0.05):
    # Through the waypoints' centres: uturn's 1 m circles leave its plans up to 0.34 m of offset, chosen
    # plan by plan, and the cross-track error along the course's legs would measure those, not the tracking.
    return run_scenario({"course": "configs/paths/uturn.yaml", "seed": seed, "noise": NOISE, "estimator": estimator,
                         "current": {"kind": "uniform", "north": 0.0, "east": east},
                         "mpc_settings": {"plan_pass_within": 0.0}})


@pytest.fixture(scope="module")
def current_runs():
    return {(est, seed): cross_current(est, seed) for est in ("ekf", "ekf-current") for seed in (0, 1)}


def test_ekf_estimate_converges_on_a_noisy_run(current_runs):
    for seed in (0, 1):
        rep = current_runs[("ekf-current", seed)]["estimator"]
        # after 60 s: position better than one fix (0.1 m), current to 0.02 m/s, converged within 30 s
        assert rep["position_rms_m"] < 0.1
        assert rep["current_rms_m_s"] < 0.02 and rep["current_final_error_m_s"] < 0.02
        assert rep["current_converged_s"] is not None and rep["current_converged_s"] < 30.0
        assert rep["current_final_estimate"][1] == pytest.approx(0.05, abs=0.02)
        assert 1.5 < rep["nis_mean"] < 6.0  # consistent: about the 4 measurements


def test_offset_free_mpc_beats_the_mpc_without_the_estimate(current_runs):
    for seed in (0, 1):
        with_estimate = current_runs[("ekf-current", seed)]
        without = current_runs[("ekf", seed)]
        # Judged on the true path: the MPC that predicts with the estimated current finishes and
        # tracks tighter; the one without it is carried off its line (it may believe it reached a
        # waypoint that its true path missed).
        assert with_estimate["finished"]
        assert with_estimate["cte_rms_m"] < without["cte_rms_m"]
        assert with_estimate["cte_max_m"] < without["cte_max_m"]


def test_scenario_is_deterministic_and_plain_data():
    sc = {"course": "configs/paths/uturn.yaml", "seed": 4, "t_max_s": 30.0, "noise": NOISE,
          "plant_scale": {"c_t": 0.8, "c_d_surge": 1.2}, "input_lag_s": [0.3, 0.1, 0.2]}
    a, b = run_scenario(sc), run_scenario(Scenario.from_dict(sc))
    assert a["path"] == b["path"] and a["cte_rms_m"] == b["cte_rms_m"] and a["estimator"] == b["estimator"]
    assert a["scenario"]["plant_scale"] == {"c_t": 0.8, "c_d_surge": 1.2}
    other = run_scenario({**sc, "seed": 5})
    assert other["path"] != a["path"]  # the seed drives the noise


def test_plant_mismatch_slows_the_plant(params):
    from kbctrl.campaign.scenario import setup_run
    from kbctrl.mpc.course import load_course
    from kbctrl.mpc.nmpc import load_mpc_settings
    sc = Scenario.from_dict({"course": "configs/paths/uturn.yaml", "plant_scale": {"c_t": 0.8, "m_kg": 1.1}})
    run = setup_run(sc, params, load_mpc_settings(params=params), load_course(sc.resolved(sc.course)))
    assert run.plant.params.c_t == pytest.approx(0.8 * params.c_t)
    assert run.plant.params.m_kg == pytest.approx(1.1 * params.m_kg)
    assert run.mpc.params == params and run.sensor is None


@pytest.mark.parametrize("bad,fragment", [
    ({"estimator": "oracle"}, "estimator"),
    ({"plant_scale": {"colour": 1.1}}, "colour"),
    ({"plant_scale": {"c_t": -1}}, "positive"),
    ({"input_lag_s": [0.1, 0.2]}, "three"),
    ({"noise": {"position_m": 0.1}}, "heading_deg"),
    ({"wind": 3}, "unknown key 'wind'"),
    ({"plant_scale": [1.1]}, "mapping"),
    ({"noise": 0.1}, "mapping"),
    ({"seed": -1}, "seed"),
    ({"input_lag_s": 0.3}, "list"),
    ({"plant_fidelity": "coupled", "plant_terms": {"lift": "yes"}}, "true or false"),
    ({"plant_fidelity": "coupled", "plant_terms": {"rudder": True}}, "unknown key 'rudder'"),
    ({"plant_terms": {"lift": False}}, "plant_fidelity: coupled"),
    ({"plant_fidelity": "exact"}, "plant_fidelity"),
    ({"fidelity": "exact"}, "'fidelity'"),
    ({"fidelity": "paper", "plant_fidelity": "paper", "plant_terms": {"lift": False}}, "plant_fidelity: coupled"),
    ({"plant_fidelity": "coupled", "plant_terms": ["lift"]}, "mapping"),
    ({"plant_scale": {"k_munk": 1.1}}, "coupled fidelity only"),
    ({"plant_scale": None}, "mapping"),
    ({"start_offset": {"heading": 10}}, "unknown key 'heading'"),
    ({"start_offset": {"psi_deg": "north"}}, "start_offset.psi_deg"),
    ({"start_offset": 10}, "mapping"),
    ({"acceptance_radius_m": 0.0}, "acceptance_radius_m"),
    ({"acceptance_radius_m": "wide"}, "acceptance_radius_m"),
    ({"noise": NOISE, "estimator_tuning": {"q_pos": 0.01}}, "unknown key 'q_pos'"),
    ({"noise": NOISE, "estimator_tuning": {"p0_current_m_s": 0.01}}, "unknown key 'p0_current_m_s'"),
    ({"noise": NOISE, "estimator_tuning": {"q_position_m": 0.0}}, "estimator_tuning.q_position_m"),
    ({"noise": NOISE, "estimator_tuning": 0.01}, "mapping"),
    ({"estimator_tuning": {"q_position_m": 0.01}}, "has none"),
])
def test_bad_scenario(bad, fragment):
    with pytest.raises(ConfigError, match=fragment):
        Scenario.from_dict({"course": "configs/paths/uturn.yaml", **bad})


def test_paper_model_mpc_steers_the_coupled_plant():
    # Scenario plant_fidelity: the MPC predicts with the paper model while the plant is coupled,
    # with a drawn Munk factor. The plant is checked by replaying the run's inputs.
    from kbctrl.campaign.scenario import setup_run
    from kbctrl.model.params import load_params
    from kbctrl.mpc.course import load_course
    from kbctrl.mpc.mission import run_mission
    from kbctrl.mpc.nmpc import load_mpc_settings
    from kbctrl.sim.simulator import Schedule

    base = {"course": "configs/paths/square.yaml", "t_max_s": 40.0, "start_offset": {"psi_deg": 30.0}}
    params = load_params()
    settings = load_mpc_settings(params=params)

    def run(**kw):
        sc = Scenario.from_dict({**base, **kw})
        course = sc.start(load_course(sc.resolved(sc.course)))
        setup = setup_run(sc, params, settings, course)
        return setup, run_mission(params, course, settings, t_max_s=sc.t_max_s, plant=setup.plant, mpc=setup.mpc)

    setup, res = run(plant_fidelity="coupled", plant_scale={"k_munk": 1.1})
    assert res.fidelity == "paper" and res.plant_fidelity == "coupled"
    assert setup.plant.params.k_munk == pytest.approx(1.1 * params.k_munk) and setup.mpc.params == params
    assert res.trajectory.states[0, 2] == pytest.approx(math.radians(30.0))
    tr = res.trajectory
    sched = Schedule(tuple(res.log_t_s), tuple(map(tuple, res.log_inputs)))
    n = len(res.log_t_s) * int(round(settings.dt_s / tr.dt_s))
    t_end = n * tr.dt_s
    replay = Simulator(params.replace(k_munk=1.1 * params.k_munk), "coupled").run(tr.states[0], sched, t_end)
    np.testing.assert_allclose(replay.states, tr.states[:n + 1], atol=1e-9)
    _, paper = run()
    assert paper.plant_fidelity == "paper"
    assert np.max(np.abs(paper.trajectory.states[:, :2] - tr.states[:, :2])) > 0.2
    # The same through run_scenario: the record names both models and its path is the coupled one.
    rec = run_scenario({**base, "plant_fidelity": "coupled", "plant_scale": {"k_munk": 1.1}})
    assert (rec["fidelity"], rec["plant_fidelity"]) == ("paper", "coupled") and rec["plant_terms"]["lift"] is True
    np.testing.assert_allclose(rec["path"]["x_m"], tr.states[::100, 0].round(4), atol=1e-9)
    off = run_scenario({**base, "plant_fidelity": "coupled", "plant_terms": {"lift": False, "crossflow": False}})
    assert off["plant_terms"] == {"coriolis": True, "munk_reduction": True, "lift": False, "crossflow": False,
                                  "segment": True}
    assert off["path"] != rec["path"]


def test_the_current_prior_spread_sets_where_the_offset_free_ekf_starts(params):
    # The EKF starts from the prior current with current_prior_sigma_m_s as its spread, and a
    # known current (the pumps' in a tank) held to 0.02 m/s keeps the estimate near the truth in
    # the first seconds of a backing start, where one held to 0.1 m/s swings by about its size.
    from kbctrl.campaign.scenario import setup_run
    from kbctrl.mpc.course import load_course
    from kbctrl.mpc.mission import run_mission
    from kbctrl.mpc.nmpc import load_mpc_settings
    sc = Scenario.from_dict({"course": "configs/paths/astern.yaml", "seed": 7, "run_id": 6, "t_max_s": 10.0,
                             "current": {"kind": "uniform", "north": 0.0, "east": 0.05}, "noise": NOISE,
                             "estimator": "ekf-current"})
    course = sc.start(load_course(sc.resolved(sc.course)))
    worst = {}
    for sigma in (0.1, 0.02):
        settings = load_mpc_settings(params=params, overrides={"current_prior_east_m_s": 0.05,
                                                               "current_prior_sigma_m_s": sigma})
        run = setup_run(sc, params, settings, course)
        run_mission(params, course, settings, t_max_s=sc.t_max_s, plant=run.plant, mpc=run.mpc, sensor=run.sensor)
        log = run.sensor.log
        assert np.allclose(log["c_hat"][0], [0.0, 0.05])                    # from the prior
        assert run.sensor.tuning.p0_current_m_s == sigma
        worst[sigma] = float(np.max(np.hypot(*np.asarray(log["c_err"]).T)))
    assert worst[0.1] > 0.04 and worst[0.02] < 0.5 * worst[0.1]   # measured 0.058 and 0.022
    with pytest.raises(ConfigError, match="current_prior_sigma_m_s"):
        load_mpc_settings(overrides={"current_prior_sigma_m_s": -0.01})


def test_a_scenario_tunes_the_filter_and_its_process_noise_sets_how_far_it_trusts_the_fixes(params):
    # Position fixes of 0.1 m each 0.4 s on the uturn course (no current, the six-state EKF). With a
    # position random walk as large as the fixes (q_position_m 0.1) the filter follows them: a
    # random walk alone (q = r) would give sigma^2 = r^2 (sqrt(5) - 1) / 2 after each fix, 0.0786 m a
    # coordinate, 0.111 m in the plane (the raw fixes 0.141), and the model's velocity can only
    # help. With less process noise than the default it averages more fixes.
    from kbctrl.campaign.scenario import setup_run
    from kbctrl.mpc.course import load_course
    from kbctrl.mpc.mission import run_mission
    from kbctrl.mpc.nmpc import load_mpc_settings
    settings = load_mpc_settings(params=params)
    rms = {}
    for name, tuning in (("default", None), ("loose", {"q_position_m": 0.1}),
                         ("tight", {"q_position_m": 0.002, "q_velocity_m_s": 0.002})):
        sc = Scenario.from_dict({"course": "configs/paths/uturn.yaml", "seed": 3, "t_max_s": 40.0, "noise": NOISE,
                                 "estimator": "ekf", **({"estimator_tuning": tuning} if tuning else {})})
        course = sc.start(load_course(sc.resolved(sc.course)))
        run = setup_run(sc, params, settings, course)
        q = np.sqrt(np.diag(run.sensor.Q))
        assert q[0] == q[1] == (tuning or {}).get("q_position_m", 0.01)
        run_mission(params, course, settings, t_max_s=sc.t_max_s, plant=run.plant, mpc=run.mpc, sensor=run.sensor)
        t, err = np.asarray(run.sensor.log["t"]), np.asarray(run.sensor.log["s_err"])
        rms[name] = float(np.sqrt(np.mean(np.sum(err[t > 10.0, :2] ** 2, axis=1))))
    walk = math.sqrt(2.0 * 0.1 * 0.1 * (math.sqrt(5.0) - 1.0) / 2.0)
    assert 0.8 * walk < rms["loose"] < 1.05 * walk            # measured 0.100 against 0.111
    assert rms["default"] < 0.6 * rms["loose"] and rms["tight"] < 0.7 * rms["default"]   # 0.048, 0.024


def test_a_scenario_can_set_every_waypoints_circle():
    from kbctrl.mpc.course import load_course
    sc = Scenario.from_dict({"course": "configs/paths/slalom.yaml", "acceptance_radius_m": 0.25,
                             "start_offset": {"x_m": 0.1}})
    course = load_course(sc.resolved(sc.course))
    assert np.all(course.radii_m == 0.3)                 # the file's
    started = sc.start(course)
    assert np.all(started.radii_m == 0.25) and started.start_xy_m[0] == pytest.approx(0.1)
    assert np.all(Scenario.from_dict({"course": "configs/paths/slalom.yaml"}).start(course).radii_m == 0.3)
