"""Course files: the shipped courses load, and each class of mistake is refused clearly."""

import numpy as np
import pytest
import yaml

from kbctrl.errors import ConfigError
from kbctrl.mpc.course import load_course

from conftest import REPO, assert_user_error, run_module

PATHS = sorted((REPO / "configs" / "paths").glob("*.yaml"))
GOOD = {"start": {"x": 0.0, "y": 0.0, "psi_deg": 0.0}, "acceptance_radius": 1.0,
        "waypoints": [[8.0, 0.0], {"x": 8.0, "y": 8.0, "radius": 0.7}]}


def test_shipped_courses_load():
    names = {p.stem for p in PATHS}
    assert {"square", "zigzag", "uturn", "behind", "close"} <= names
    for path in PATHS:
        course = load_course(path)
        assert course.n >= 2 and np.all(course.radii_m > 0)


def test_a_shipped_course_by_name_and_a_name_that_is_none(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)   # no file of these names here
    assert load_course("slalom").name == "slalom" and load_course("slalom.yaml").n == load_course("slalom").n
    with pytest.raises(ConfigError) as err:
        load_course("slalomm")
    msg = str(err.value)
    assert msg.startswith("slalomm: no such course file") and all(p.stem in msg for p in PATHS), msg
    # the campaign CLI's --spec takes names the same way
    proc = run_module("kbctrl.campaign", "--spec", "tank_squares", "--out", str(tmp_path / "out"))
    assert_user_error(proc, "tank_squares: no such campaign file", "tank_square")
    assert not (tmp_path / "out").exists()


def test_format_and_geometry(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(GOOD))
    c = load_course(path)
    assert c.name == "c" and c.radii_m.tolist() == [1.0, 0.7]
    assert c.length_m == pytest.approx(16.0)
    p0, t, length = c.segment(1)
    assert p0.tolist() == [8.0, 0.0] and t.tolist() == [0.0, 1.0] and length == 8.0
    # Segment 1 runs east: a point south of it is to its right (positive cross-track).
    assert c.cross_track_m(1, np.array([7.0, 3.0]))[0] == pytest.approx(1.0)


def _with(**changes):
    data = yaml.safe_load(yaml.safe_dump(GOOD))
    for key, value in changes.items():
        if value is None:
            data.pop(key)
        else:
            data[key] = value
    return data


BAD = {
    "missing start": (_with(start=None), "missing key 'start'"),
    "missing psi": (_with(start={"x": 0, "y": 0}), "missing key 'psi_deg'"),
    "non-numeric": (_with(waypoints=[[8.0, "east"], [1, 1]]), "waypoints[0] y"),
    "non-finite": (_with(waypoints=[[8.0, float("nan")], [1, 1]]), "finite"),
    "no waypoints": (_with(waypoints=[]), "non-empty"),
    "repeated waypoint": (_with(waypoints=[[8.0, 0.0], [8.0, 0.0]]), "waypoints[1]"),
    "waypoint on the start": (_with(waypoints=[[0.0, 0.0], [8.0, 0.0]]), "repeats the start"),
    "negative radius": (_with(waypoints=[[8.0, 0.0], {"x": 1, "y": 1, "radius": -0.5}]), "waypoints[1].radius"),
    "negative default radius": (_with(acceptance_radius=-1.0), "acceptance_radius"),
    "unknown key": (_with(speed=3), "unknown key 'speed'"),
    "unknown waypoint key": (_with(waypoints=[{"x": 1, "y": 2, "z": 3}]), "unknown key 'z'"),
    "three coordinates": (_with(waypoints=[[1, 2, 3]]), "expected [x, y]"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_course_is_refused(tmp_path, case):
    data, fragment = BAD[case]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        load_course(path)
    assert str(path) in str(err.value) and fragment in str(err.value), str(err.value)


@pytest.mark.parametrize("case", ["non-finite", "repeated waypoint", "negative radius", "unknown key"])
def test_cli_refuses_bad_course_and_runs_nothing(tmp_path, case):
    data, fragment = BAD[case]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    proc = run_module("kbctrl.mpc", "--waypoints", str(path), "--out", str(out), "--json", str(tmp_path / "s.json"))
    assert_user_error(proc, str(path), fragment)
    assert not out.exists() and not (tmp_path / "s.json").exists()


def test_cli_refuses_missing_file_and_bad_options(tmp_path):
    assert_user_error(run_module("kbctrl.mpc", "--waypoints", str(tmp_path / "none.yaml")), "cannot read")
    square = str(REPO / "configs" / "paths" / "square.yaml")
    assert_user_error(run_module("kbctrl.mpc", "--waypoints", square, "--solver", "magic"), "--solver")
    assert_user_error(run_module("kbctrl.mpc", "--waypoints", square, "--t-max", "-5"), "--t-max")
    assert_user_error(run_module("kbctrl.mpc"), "--waypoints")


def test_turn_round_ends_where_the_predicted_heading_comes_round():
    # First waypoint dead astern: a turn round (to starboard, the default side). Stages whose
    # predicted heading is still more than 90 deg from the LOS reference (south, 180 deg) are
    # told to turn on, 90 deg beyond their own predicted heading; the stages predicted to have
    # come round follow LOS, without cross-track cost while the turn round lasts.
    from kbctrl.mpc import guidance as G
    course = load_course(REPO / "configs" / "paths" / "behind.yaml")
    g = G.Guidance(course, lookahead_m=2.5, r_turn_m=1.0)
    psi_pred = np.radians([0.0, 30.0, 60.0, 85.0, 95.0, 120.0, 180.0, 200.0])
    xy_pred = np.zeros((len(psi_pred), 2))
    st = g.stage_params(xy_pred, np.zeros(2), 0.0, psi_pred)
    turning = np.degrees(psi_pred) < 90.0
    assert np.all(st[turning, G.M_FIX] == 1) and np.all(st[~turning, G.M_LOS] == 1)
    ref = np.degrees(np.arctan2(st[turning, G.HY], st[turning, G.HX]))
    np.testing.assert_allclose(ref, np.degrees(psi_pred[turning]) + 90.0, atol=1e-9)
    assert np.all(st[:, G.W_CTE] == 0)
    # Without predicted headings every stage turns on from the present heading (the first plan).
    first = g.stage_params(xy_pred, np.zeros(2), 0.0)
    assert np.all(first[:, G.M_FIX] == 1) and np.allclose(first[:, [G.HX, G.HY]], [0.0, 1.0])
    # Pointing along the path there is no turn round: LOS with cross-track cost at every stage.
    along = g.stage_params(xy_pred, np.zeros(2), np.pi, np.full(len(psi_pred), np.pi))
    assert np.all(along[:, G.M_LOS] == 1) and np.all(along[:, G.W_CTE] == 1)
