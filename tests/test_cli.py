"""Every command: one vocabulary, the kbctrl entry point, and one line with exit 2 for each class of bad input.

The bad inputs run in-process through the same run_cli the commands use (fast); a few
run as real processes, through ``kbctrl`` and ``python -m``, to check the entry points.
"""
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from kbctrl.analysis import cli as analysis_cli
from kbctrl.breakpoint import cli as breakpoint_cli
from kbctrl.campaign import cli as campaign_cli
from kbctrl.errors import run_cli
from kbctrl.identify import cli as identify_cli
from kbctrl.identify import excitation_schedule, simulate_log
from kbctrl.model.params import load_params
from kbctrl.mpc import cli as mpc_cli
from kbctrl.resources import shipped
from kbctrl.sim import cli as sim_cli

from conftest import REPO, assert_user_error, run_module

MAINS = {"sim": sim_cli.main, "mpc": mpc_cli.main, "breakpoint": breakpoint_cli.main,
         "analysis": analysis_cli.main, "campaign": campaign_cli.main, "identify": identify_cli.main}
# The least each command needs to run (kept short where it computes).
BASE = {"sim": ["--t-end", "2"], "mpc": ["--waypoints", "uturn", "--t-max", "2"],
        "breakpoint": ["--theta-end", "40"], "analysis": ["--controller", "lqr"],
        "campaign": ["--spec", "breakpoint_sweep"], "identify": ["--log", "{d}/good.csv", "--fit", "c_t"]}


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "latin1.yaml").write_bytes("name: 'Caf\u00e9'\n".encode("latin-1"))
    (d / "empty.yaml").write_text("")
    (d / "list.yaml").write_text("- 1\n- 2\n")
    vessel = yaml.safe_load(shipped("knifebot.yaml").read_text())
    vessel["c_t"]["value"] = 5000.0              # valid-looking, but the steady state diverges
    (d / "diverging.yaml").write_text(yaml.safe_dump(vessel))
    (d / "a_file").write_text("not a folder\n")
    # Logs for kbctrl.identify: one good, and one for each way a log can be unusable.
    params = load_params()
    good = simulate_log(params, excitation_schedule(params, 30.0), 30.0).to_csv(d / "good.csv")
    lines = good.read_text().splitlines()
    (d / "nocol.csv").write_text("\n".join(",".join(ln.split(",")[:-1]) for ln in lines) + "\n")
    (d / "backwards.csv").write_text("\n".join(lines[:40] + [lines[12]] + lines[40:]) + "\n")
    (d / "nan.csv").write_text("\n".join(lines[:30] + [lines[30].replace(lines[30].split(",")[1], "nan", 1)]
                                         + lines[31:]) + "\n")
    (d / "short.csv").write_text("\n".join(lines[:11]) + "\n")
    (d / "tow.csv").write_text("speed_m_s\n0.1\n0.2\n")
    return d


def _cases():
    rows = []
    for cmd in MAINS:
        # the vessel file (campaign: the spec) that is not UTF-8, empty, or not a mapping
        option = "--spec" if cmd == "campaign" else "--config"
        for name, fragment in (("latin1.yaml", "not UTF-8"), ("empty.yaml", "empty"), ("list.yaml", "mapping")):
            rows.append((cmd, [option, "{d}/" + name], [name, fragment]))
        rows.append((cmd, [option, "{d}/absent.yaml"], ["absent.yaml"]))
        # an output that cannot be created
        rows.append((cmd, ["--json", "{d}/a_file/out.json"], ["--json", "a_file is a file"]))
        if cmd == "identify":                     # its --out is a file (the fitted config or the schedule)
            rows.append((cmd, ["--out", "{d}/a_file/fitted.yaml"], ["--out", "a_file is a file"]))
        else:
            rows.append((cmd, ["--out", "{d}/a_file"], ["--out", "is a file"]))
        rows.append((cmd, ["--fidelity", "exact"], ["--fidelity", "invalid choice"]))
        rows.append((cmd, ["--no-such-flag"], ["unrecognized arguments"]))
    # values that make the steady-state solver diverge
    for cmd in ("mpc", "analysis"):
        rows.append((cmd, ["--config", "{d}/diverging.yaml"], ["diverging.yaml", "c_t = 5000"]))
    rows.append(("mpc", ["--waypoints", "{d}/latin1.yaml"], ["latin1.yaml", "not UTF-8"]))
    rows.append(("mpc", ["--solver", "newton"], ["--solver", "invalid choice"]))
    rows.append(("mpc", ["--budget-ms", "-1"], ["--budget-ms", ">= 0"]))
    rows.append(("mpc", ["--f-step", "2"], ["f_step_hz", "exceeds one sample's rate limit"]))
    rows.append(("analysis", ["--controller", "mpc"], ["--controller", "invalid choice"]))
    rows.append(("breakpoint", ["--objective", "speed"], ["--objective", "invalid choice"]))
    rows.append(("sim", ["--current", "0.1"], ["--current"]))
    # a log with a missing column, a time that goes back, a NaN, too few samples; bad options
    rows.append(("identify", ["--log", "{d}/nocol.csv"], ["nocol.csv", "missing column 'alpha_rad'"]))
    rows.append(("identify", ["--log", "{d}/backwards.csv"], ["backwards.csv", "time must strictly increase"]))
    rows.append(("identify", ["--log", "{d}/nan.csv"], ["nan.csv", "line 31", "expected a finite number"]))
    rows.append(("identify", ["--log", "{d}/short.csv"], ["short.csv", "too short"]))
    rows.append(("identify", ["--log", "{d}/latin1.yaml"], ["latin1.yaml", "not UTF-8"]))
    rows.append(("identify", ["--validate", "{d}/short.csv"], ["short.csv", "too short"]))
    rows.append(("identify", ["--tow", "{d}/tow.csv"], ["tow.csv", "missing column 'force_n'"]))
    rows.append(("identify", ["--fit", "c_q"], ["--fit", "'c_q' is not a fittable config key"]))
    rows.append(("identify", ["--fit", "k_munk"], ["--fit", "coupled fidelity only"]))
    rows.append(("identify", ["--columns", "t_s"], ["--columns", "NAME=COLUMN"]))
    rows.append(("identify", ["--columns", "t_s=time"], ["good.csv", "missing column 't_s' (mapped to 'time')"]))
    rows.append(("identify", ["--plot", "{d}/a_file"], ["--plot", "is a file, expected a folder"]))
    rows.append(("identify", ["--horizon-s", "-1"], ["--horizon-s", "positive"]))
    rows.append(("identify", ["--design", "--duration-s", "0"], ["--duration-s", "positive"]))
    return rows


@pytest.mark.parametrize("cmd,extra,fragments", _cases(),
                         ids=lambda x: x if isinstance(x, str) else "-".join(map(str, x))[:40].replace("{d}/", ""))
def test_bad_input_is_one_line_and_exit_2(cmd, extra, fragments, bad_files, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)                   # a default output folder would land here
    args = [a.replace("{d}", str(bad_files)) for a in BASE[cmd] + extra]
    with pytest.raises(SystemExit) as exc:
        run_cli(MAINS[cmd], args)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert exc.value.code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert not (tmp_path / "runs").exists()       # nothing half-written
    assert not (bad_files / "a_file").is_dir()


def test_every_command_shares_the_vocabulary():
    for main in MAINS.values():
        with pytest.raises(SystemExit):
            run_cli(main, ["--help"])
    for cmd in MAINS:
        text = subprocess.run([sys.executable, "-m", f"kbctrl.{cmd}", "--help"], capture_output=True, text=True,
                              cwd=REPO, timeout=120).stdout
        for flag in ("--config", "--out", "--plot", "--json", "--fidelity", "--quiet"):
            assert re.search(rf"{flag}\b", text), (cmd, flag)


def test_kbctrl_command_equals_python_m(tmp_path):
    exe = Path(sys.executable).with_name("kbctrl")
    if not exe.exists():
        pytest.skip("the kbctrl console script is not installed next to this Python")
    listing = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert listing.returncode == 0
    for cmd in MAINS:
        assert re.search(rf"^\s+{cmd}\s", listing.stdout, re.M), cmd
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    p1 = subprocess.run([str(exe), "sim", "--t-end", "3", "--quiet", "--json", str(a)], capture_output=True,
                        text=True, timeout=120, cwd=tmp_path)
    p2 = run_module("kbctrl.sim", "--t-end", "3", "--quiet", "--json", str(b), cwd=tmp_path)
    assert p1.returncode == p2.returncode == 0, (p1.stderr, p2.stderr)
    assert a.read_text() == b.read_text()
    bad = subprocess.run([str(exe), "fly"], capture_output=True, text=True, timeout=60)
    assert_user_error(bad, "unknown command 'fly'")


def test_shipped_files_resolve_from_any_folder(tmp_path):
    # A course by name from an empty folder, and outputs under that folder.
    proc = run_module("kbctrl.mpc", "--waypoints", "uturn", "--t-max", "4", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1 and (runs[0] / "summary.json").is_file()


def test_a_wheel_runs_from_an_empty_folder(tmp_path):
    # Build the wheel, install it alone into a fresh venv (dependencies from this environment),
    # and run the commands from an empty folder: configs and courses come from the package.
    wheels, venv, empty = tmp_path / "dist", tmp_path / "venv", tmp_path / "empty"
    empty.mkdir()
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(REPO),
                    "-w", str(wheels)], check=True, capture_output=True, timeout=300, cwd=tmp_path)
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    (wheel,) = wheels.glob("kbctrl-*.whl")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True,
                   capture_output=True, timeout=300)
    where = subprocess.run([str(py), "-c", "import kbctrl; print(kbctrl.__file__); print(kbctrl.load_params().source)"],
                           capture_output=True, text=True, cwd=empty, timeout=120)
    lib, config = where.stdout.split()
    assert str(venv) in lib and str(venv) in config and config.endswith("configs/knifebot.yaml"), where.stdout
    listing = subprocess.run([str(venv / "bin" / "kbctrl"), "--help"], capture_output=True, text=True, timeout=60)
    assert all(cmd in listing.stdout for cmd in MAINS), listing.stdout
    run = subprocess.run([str(venv / "bin" / "kbctrl"), "mpc", "--waypoints", "uturn", "--t-max", "4", "--quiet"],
                         capture_output=True, text=True, cwd=empty, timeout=300)
    assert run.returncode == 0, run.stderr
    run = subprocess.run([str(py), "-m", "kbctrl.mpc", "--waypoints", "uturn", "--t-max", "4", "--quiet"],
                         capture_output=True, text=True, cwd=empty, timeout=300)
    assert run.returncode == 0, run.stderr
    assert len(list((empty / "runs").iterdir())) == 2
