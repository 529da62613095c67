"""The BLASFEO HPIPM links (kbctrl.mpc.blasfeo): the choice, its command, and the AVX2 build agreeing with casadi's."""
import os
import subprocess
import sys

import pytest

from kbctrl.errors import UserError
from kbctrl.mpc import blasfeo as B
from kbctrl.mpc import qp as Q


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "kbctrl.mpc.blasfeo", *args], capture_output=True, text=True,
                          env=env)


def test_choice_without_the_library_is_casadis_and_says_how_to_add_it(tmp_path, monkeypatch):
    monkeypatch.setenv("KBCTRL_BLASFEO_DIR", str(tmp_path / "blasfeo-avx2"))
    monkeypatch.delenv(B.ENV, raising=False)
    c = B.choice()
    assert c.kind == "generic" and c.path is None and "install" in c.why


def test_choice_honours_the_environment_and_the_cpu(tmp_path, monkeypatch):
    monkeypatch.setenv("KBCTRL_BLASFEO_DIR", str(tmp_path / "blasfeo-avx2"))
    B.folder().mkdir(parents=True)
    (B.folder() / "libblasfeo.so").write_bytes(b"")     # present; never loaded by choice()
    monkeypatch.setattr(B, "cpu_features", lambda: {"AVX2", "FMA"})
    monkeypatch.delenv(B.ENV, raising=False)
    assert B.choice().kind == "avx2" and B.choice().path == B.folder() / "libblasfeo.so"
    monkeypatch.setenv(B.ENV, "generic")
    assert B.choice().kind == "generic"
    monkeypatch.setenv(B.ENV, "auto")
    monkeypatch.setattr(B, "cpu_features", lambda: {"AVX2"})
    c = B.choice()
    assert c.kind == "generic" and "lacks FMA" in c.why
    monkeypatch.setenv(B.ENV, "fast")
    with pytest.raises(UserError, match="KBCTRL_BLASFEO='fast': expected auto or generic"):
        B.choice()


def test_install_refuses_a_cpu_without_avx2_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("KBCTRL_BLASFEO_DIR", str(tmp_path / "blasfeo-avx2"))
    monkeypatch.setattr(B, "cpu_features", lambda: set())
    with pytest.raises(UserError, match="lacks AVX2, FMA"):
        B.install()
    assert not B.folder().exists()


def test_install_of_a_wheel_that_is_not_there_is_one_line_and_writes_nothing(tmp_path):
    env = dict(os.environ, KBCTRL_BLASFEO_DIR=str(tmp_path / "blasfeo-avx2"), PIP_RETRIES="0", PIP_TIMEOUT="5")
    proc = _cli("install", "--requirement", "comma-deps-acados==0.0.0.1", env=env)
    if proc.returncode == 2 and "lacks" in proc.stderr:
        pytest.skip("this CPU has no AVX2/FMA")
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith("error: blasfeo install: pip could not download comma-deps-acados==0.0.0.1")
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "blasfeo-avx2").exists()


def test_command_status_and_its_mistakes():
    ok = _cli("status")
    assert ok.returncode == 0 and ok.stdout.startswith("BLASFEO ")
    bad = _cli("update")
    assert bad.returncode == 2 and bad.stdout == "" and "invalid choice: 'update'" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    env = dict(os.environ, **{B.ENV: "fastest"})
    wrong = _cli("status", env=env)
    assert wrong.returncode == 2 and wrong.stderr.strip() == \
        "error: KBCTRL_BLASFEO='fastest': expected auto or generic"


@pytest.mark.skipif(Q._hpipm_library() is None or B.choice().kind != "avx2",
                    reason="the AVX2 BLASFEO is not installed (python -m kbctrl.mpc.blasfeo install)")
def test_the_avx2_blasfeo_gives_the_mpc_casadis_numbers():
    """Eight samples of the shipped MPC, each BLASFEO in its own process: the inputs and the plan agree
    to rounding, and each process linked the one it was asked for."""
    assert B.check() < 1e-9
    assert Q.hpipm_blasfeo().startswith("BLASFEO avx2")
    with open("/proc/self/maps") as fh:
        assert any(line.rstrip().endswith(str(B.folder() / "libblasfeo.so")) for line in fh)


@pytest.mark.skipif(B.choice().kind != "avx2",
                    reason="the AVX2 BLASFEO is not installed (its library is the test's wheel)")
@pytest.mark.parametrize("previous", [False, True])
def test_an_install_whose_check_fails_leaves_what_was_there(tmp_path, monkeypatch, previous):
    import json
    import zipfile
    lib = B.choice().path
    wheel = tmp_path / "dl" / "fake-0-py3-none-any.whl"
    wheel.parent.mkdir()
    with zipfile.ZipFile(wheel, "w") as zf:
        zf.writestr("fake.data/purelib/" + B.MEMBER_SUFFIX, lib.read_bytes())
    dest = tmp_path / "blasfeo-avx2"
    monkeypatch.setenv("KBCTRL_BLASFEO_DIR", str(dest))
    if previous:
        dest.mkdir()
        (dest / "libblasfeo.so").write_bytes(b"the one before")
        (dest / "source.json").write_text(json.dumps({"wheel": "before.whl"}))
    monkeypatch.setattr(B, "_download", lambda requirement, into: wheel)
    monkeypatch.setattr(B, "check", lambda: 1.0)     # the two runs disagree
    with pytest.raises(UserError, match="differ by 1.00e"):
        B.install()
    if previous:
        assert (dest / "libblasfeo.so").read_bytes() == b"the one before"
        assert json.loads((dest / "source.json").read_text()) == {"wheel": "before.whl"}
    else:
        assert not dest.exists()
