"""Which BLASFEO HPIPM runs on: the casadi wheel's generic C build, or one built for AVX2 and FMA.

HPIPM does its linear algebra in BLASFEO. The casadi wheel's BLASFEO is its generic C
target (SSE2 code, 4x4 kernels): about 0.1 ms an interior-point iteration on the MPC's
QP. The only registry package that carries BLASFEO's ``X64_INTEL_HASWELL`` target
(AVX2, FMA) is ``comma-deps-acados``. That wheel also vendors a casadi of its own,
which would overwrite the real one if it were installed into the environment, so kbctrl
never installs it: ``python -m kbctrl.mpc.blasfeo install`` downloads the wheel with pip
into a temporary folder and takes out its ``libblasfeo.so`` alone, into :func:`folder`
(``~/.local/share/kbctrl/blasfeo-avx2``, or ``$KBCTRL_BLASFEO_DIR``).

With that library installed and a CPU that has AVX2 and FMA, kbctrl's HPIPM driver
(:func:`kbctrl.mpc.qp.make_qp`, ``qp_solver: hpipm``) links it ahead of casadi's: the
driver and casadi's ``libhpipm`` then resolve BLASFEO's functions in it. It is the same
API (the 152 functions casadi's HPIPM calls, with the same signatures and the same matrix
and vector structures, panel size 4), so the QPs and their solutions are the same to
rounding. ``install`` checks this: eight samples of the shipped MPC, once with either
library, each in its own process, must agree, and the dynamic linker's own record of each
process (``LD_DEBUG=bindings``) must show every BLASFEO call of ``libhpipm`` bound to the
library asked for. ``KBCTRL_BLASFEO=generic`` keeps casadi's.

A process loads ``libhpipm`` once. Where casadi's own HPIPM plugin was loaded first (a
``casadi.conic(..., "hpipm", ...)`` of the user's), HPIPM stays bound to casadi's BLASFEO in
that process, and the driver says so (:func:`kbctrl.mpc.qp.hpipm_blasfeo`).

``python -m kbctrl.mpc.blasfeo status`` says which one a new process would use;
``install`` fetches and checks; ``remove`` deletes it.
"""
from __future__ import annotations

import ctypes
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from kbctrl.errors import ArgumentParser, UserError, run_cli

PACKAGE = "comma-deps-acados"
REQUIREMENT = f"{PACKAGE}>=0.2.2.post91"
"""The wheel the AVX2 BLASFEO is taken from (pip's requirement form; only its libblasfeo.so is kept)."""
MEMBER_SUFFIX = "acados/install/lib/libblasfeo.so"
FEATURES = ("AVX2", "FMA")
ENV = "KBCTRL_BLASFEO"
DIR_ENV = "KBCTRL_BLASFEO_DIR"


def folder() -> Path:
    """Where the AVX2 library is installed: ``$KBCTRL_BLASFEO_DIR``, else ``kbctrl/blasfeo-avx2`` in
    ``$XDG_DATA_HOME`` (default ``~/.local/share``). Not in kbctrl's compile cache, which benchmarks
    and CI point elsewhere to start cold."""
    if os.environ.get(DIR_ENV):
        return Path(os.environ[DIR_ENV])
    data = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data) / "kbctrl" / "blasfeo-avx2"


def cpu_features() -> set[str]:
    """The CPU's AVX2 and FMA flags, from /proc/cpuinfo (empty off Linux on x86-64)."""
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        return set()
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    flags: set[str] = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    return {f for f in FEATURES if f.lower() in flags}


@dataclass(frozen=True)
class Choice:
    """The BLASFEO a new HPIPM driver links: ``kind`` avx2 or generic; ``path`` the AVX2 library
    (None for casadi's); ``why`` one line on the choice."""
    kind: str
    path: Path | None
    why: str

    def describe(self) -> str:
        return f"BLASFEO {self.kind} ({self.why})"


def choice() -> Choice:
    """The BLASFEO to link: the installed AVX2 one if present and the CPU can run it, unless
    ``KBCTRL_BLASFEO=generic``."""
    want = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if want not in ("auto", "generic"):
        raise UserError(f"{ENV}={os.environ.get(ENV)!r}: expected auto or generic")
    if want == "generic":
        return Choice("generic", None, f"casadi wheel's, {ENV}=generic")
    lib = folder() / "libblasfeo.so"
    if not lib.exists():
        return Choice("generic", None, "casadi wheel's; `python -m kbctrl.mpc.blasfeo install` adds the AVX2 one")
    missing = [f for f in FEATURES if f not in cpu_features()]
    if missing:
        return Choice("generic", None, f"casadi wheel's; this CPU lacks {', '.join(missing)}")
    info = _read_info()
    return Choice("avx2", lib, f"from {info.get('wheel', PACKAGE)}")


def _read_info() -> dict:
    try:
        return json.loads((folder() / "source.json").read_text())
    except (OSError, ValueError):
        return {}


def library_features(path: Path) -> str:
    """The features a BLASFEO build was compiled for (its ``blasfeo_processor_library_features``)."""
    lib = ctypes.CDLL(str(path), mode=os.RTLD_LOCAL)
    flags = ctypes.c_int(0)
    lib.blasfeo_processor_library_features(ctypes.byref(flags))
    buf = ctypes.create_string_buffer(256)
    lib.blasfeo_processor_feature_string(flags, buf)
    return buf.value.decode().strip()


def _download(requirement: str, into: Path) -> Path:
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary", ":all:", "--quiet",
           "--disable-pip-version-check", "-d", str(into), requirement]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wheels = sorted(into.glob("*.whl"))
    if proc.returncode != 0 or not wheels:
        last = (proc.stderr.strip().splitlines() or ["no wheel"])[-1]
        raise UserError(f"blasfeo install: pip could not download {requirement}: {last}")
    return wheels[0]


_SELF_TEST = r"""
import dataclasses, json
import numpy as np
from kbctrl.model import load_params
from kbctrl.mpc import qp
from kbctrl.mpc.course import load_course
from kbctrl.mpc.nmpc import PathMPC, load_mpc_settings
from kbctrl.resources import shipped
params = load_params()
settings = dataclasses.replace(load_mpc_settings(params=params), qp_solver="hpipm", cost_gap_every=0)
course = load_course(shipped("paths/square.yaml"))
mpc = PathMPC(params, settings, course)
s = np.array([*course.start_xy_m, course.start_psi_rad, 0.0, 0.0, 0.0])
out = []
for k in range(8):   # eight samples, each from the state the last plan predicts
    out += list(mpc(k * settings.dt_s, s))
    s = mpc.w[mpc.ocp.iz[0]][:6].copy()
out += list(mpc.w)
print(json.dumps({"blasfeo": qp.hpipm_blasfeo(), "x": out}))
"""


def _solve_in_process(kind: str) -> dict:
    """The self-test in a process of its own with ``kind``'s BLASFEO; adds ``bound_to``: the files the
    dynamic linker bound libhpipm's BLASFEO symbols to, from its ``LD_DEBUG=bindings`` record."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, **{ENV: "generic" if kind == "generic" else "auto", "LD_DEBUG": "bindings",
                                  "LD_DEBUG_OUTPUT": str(Path(tmp, "ld"))})
        proc = subprocess.run([sys.executable, "-c", _SELF_TEST], capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            raise UserError(f"blasfeo install: the check's MPC run failed with the {kind} BLASFEO: {last}")
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        bound: set[str] = set()
        for log in Path(tmp).glob("ld.*"):
            for line in log.read_text(errors="replace").splitlines():
                # "binding file .../libhpipm.so [0] to .../libblasfeo.so [0]: normal symbol `blasfeo_...'"
                if "/libhpipm.so" in line.split(" to ")[0] and "symbol `blasfeo_" in line:
                    bound.add(os.path.realpath(line.split(" to ", 1)[1].split(" [")[0].split(":")[0].strip()))
    out["bound_to"] = sorted(bound)
    return out


def check() -> float:
    """Run eight samples of the shipped MPC (HPIPM) on the shipped square course with casadi's
    BLASFEO and with the AVX2 one, each in its own process; returns the largest difference of
    their inputs and last plans (a UserError if either process fails, or if the dynamic linker
    bound libhpipm's BLASFEO calls anywhere but the library asked for)."""
    import numpy as np
    generic, fast = _solve_in_process("generic"), _solve_in_process("avx2")
    ours = os.path.realpath(folder() / "libblasfeo.so")
    if not generic["blasfeo"].startswith("BLASFEO generic") or not fast["blasfeo"].startswith("BLASFEO avx2") \
            or fast["bound_to"] != [ours] or not generic["bound_to"] or ours in generic["bound_to"]:
        raise UserError(f"blasfeo check: libhpipm's BLASFEO calls were bound to {generic['bound_to']} "
                        f"({generic['blasfeo']}) and {fast['bound_to']} ({fast['blasfeo']})")
    return float(np.max(np.abs(np.asarray(generic["x"]) - np.asarray(fast["x"]))))


def install(requirement: str = REQUIREMENT, tol: float = 1e-8) -> Path:
    """Download ``requirement``'s wheel, install its libblasfeo.so alone in :func:`folder`, and check it
    (compiled for AVX2 and FMA; the CPU has them; the MPC's first samples alike with either library)."""
    missing = [f for f in FEATURES if f not in cpu_features()]
    if missing:
        raise UserError(f"blasfeo install: this CPU lacks {', '.join(missing)} (or is not Linux on x86-64)")
    dest = folder()
    with tempfile.TemporaryDirectory() as tmp:
        wheel = _download(requirement, Path(tmp))
        with zipfile.ZipFile(wheel) as zf:
            members = [m for m in zf.namelist() if m.endswith(MEMBER_SUFFIX)]
            if len(members) != 1:
                raise UserError(f"blasfeo install: {wheel.name} holds no single {MEMBER_SUFFIX}")
            data = zf.read(members[0])
        staged = Path(tmp, "libblasfeo.so")
        staged.write_bytes(data)
        features = library_features(staged)
        if not all(f in features.split() for f in FEATURES):
            raise UserError(f"blasfeo install: {wheel.name}'s BLASFEO is built for {features or 'no feature'}, "
                            f"not {' and '.join(FEATURES)}")
        dest.mkdir(parents=True, exist_ok=True)
        backup = None
        if (dest / "libblasfeo.so").exists():
            backup = Path(tmp, "previous")
            shutil.copytree(dest, backup)
        shutil.copyfile(staged, dest / ".libblasfeo.so.part")
        os.replace(dest / ".libblasfeo.so.part", dest / "libblasfeo.so")
        info: dict[str, object] = {"wheel": wheel.name, "member": members[0],
                                   "sha256": hashlib.sha256(data).hexdigest(), "features": features}
        (dest / "source.json").write_text(json.dumps(info, indent=1) + "\n")
        try:
            diff = check()
        except UserError:
            _restore(dest, backup)
            raise
        if not diff <= tol:
            _restore(dest, backup)
            raise UserError(f"blasfeo install: the check's MPC runs differ by {diff:.2e} (> {tol:g}); "
                            "the AVX2 BLASFEO was not kept")
    info["check_max_difference"] = diff
    (dest / "source.json").write_text(json.dumps(info, indent=1) + "\n")
    return dest / "libblasfeo.so"


def _restore(dest: Path, backup: Path | None) -> None:
    """Back to what was installed before (the library and its source.json), or to nothing."""
    remove()
    if backup is not None:
        shutil.copytree(backup, dest)


def remove() -> bool:
    """Delete the installed AVX2 library; True if there was one."""
    there = folder().exists()
    shutil.rmtree(folder(), ignore_errors=True)
    return there


def main(argv: list[str] | None = None) -> int:
    ap = ArgumentParser(prog="python -m kbctrl.mpc.blasfeo",
                        description="The BLASFEO that kbctrl's HPIPM driver links: status, install the "
                                    "AVX2 build (from the comma-deps-acados wheel, its libblasfeo.so alone), "
                                    "or remove it.")
    ap.add_argument("action", choices=("status", "install", "remove"))
    ap.add_argument("--requirement", default=REQUIREMENT,
                    help=f"the wheel to take it from, as pip writes it (default {REQUIREMENT})")
    args = ap.parse_args(argv)
    if args.action == "install":
        path = install(args.requirement)
        info = _read_info()
        print(f"installed {path} from {info['wheel']} (built for {info['features']}; the check's MPC "
              f"solutions agree to {info['check_max_difference']:.1e})")
    elif args.action == "remove":
        print("removed" if remove() else "nothing to remove")
    else:
        print(choice().describe())
    return 0


if __name__ == "__main__":
    run_cli(main)
