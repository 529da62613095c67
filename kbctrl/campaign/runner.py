"""Monte Carlo campaigns and grid sweeps: many runs, on local processes or a Dask cluster.

``python -m kbctrl.campaign --spec configs/campaigns/NAME.yaml [--workers N]
[--dask ADDRESS | --dask-local] [--out DIR] [--resume]``

A *spec* (YAML) says what to run; every run is independent, so the runs can go to
any engine in any order:

``kind: scenarios`` (the default)
    ``runs`` closed-loop MPC runs of a course (:func:`kbctrl.campaign.scenario.run_scenario`).
    Every key of :class:`kbctrl.campaign.scenario.Scenario` may be given (course, current,
    noise, plant_scale, input_lag_s, estimator, solver, t_max_s, fidelity,
    plant_fidelity, plant_terms, start_offset, ...), and any value in them, at any
    depth, may be a distribution instead of a constant::

        current: {kind: uniform, north: 0.0, east: {dist: uniform, low: 0.04, high: 0.06}}
        plant_scale: {c_t: {dist: normal, mean: 1.0, std: 0.1, low: 0.7, high: 1.3}}
        start_offset: {psi_deg: {dist: uniform, low: -45, high: 45}}

    Distributions (:data:`DISTRIBUTIONS`): ``uniform`` (low, high), ``normal``
    (mean, std, optional low/high: clipped), ``loguniform`` (low, high > 0) and
    ``choice`` (values, optional p). ``success`` optionally tightens what counts as a
    success beyond finishing the course: ``{cte_max_m: 2.0, cte_rms_m: 0.5}``.
``kind: breakpoint``
    :func:`kbctrl.breakpoint.optimise_breakpoint` at every point of the grid
    ``theta_end_deg x f_hz x speed_m_s`` (each a number or a list).

Seeds. Run i draws its values from its own generator,
``numpy.random.default_rng(SeedSequence(seed, spawn_key=(i,)))``: the first draw
is the scenario's own seed (for its measurement noise), then the distributions in
the order they appear in the spec. A run's scenario therefore depends only on
(spec, i), never on the engine, the number of workers or the order the runs end
in; two specs that differ only in constants (e.g. the estimator) see the same
currents, noise and parameter errors run for run.

Results. The output folder holds ``spec.yaml`` (a copy of the spec),
``results.jsonl`` (one JSON record per run, appended as soon as the run ends by a
single ``write`` of the whole line on an ``O_APPEND`` descriptor, then
``fsync``: a killed campaign leaves at most a partial last line, which
``--resume`` cuts off before it runs the runs not yet recorded) and, at the end,
``summary.json`` and the plots. A run that raises is recorded with an ``error``
and counts as a failure; it is not retried by ``--resume``.
"""
from __future__ import annotations

import functools
import itertools
import json
import math
import os
import signal
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from kbctrl.breakpoint.optimise import OBJECTIVES, check_request, optimise_breakpoint
from kbctrl.campaign.scenario import Scenario, run_scenario
from kbctrl.errors import ConfigError, UserError
from kbctrl.io import atomic_write_text, jsonable, write_json
from kbctrl.model.config import check_keys, number, read_yaml
from kbctrl.model.dynamics import FIDELITIES
from kbctrl.model.params import load_params
from kbctrl.mpc.course import load_course
from kbctrl.progress import ProgressBar
from kbctrl.resources import resolve

KINDS = ("scenarios", "breakpoint")
RESULTS_FILE = "results.jsonl"
SPEC_FILE = "spec.yaml"
SUMMARY_FILE = "summary.json"
PERCENTILES = (5, 50, 95)

CAMPAIGN_KEYS = ("kind", "name", "description", "runs", "seed", "success")
SCENARIO_KEYS = tuple(f.name for f in fields(Scenario) if f.name not in ("seed", "run_id"))
SUCCESS_KEYS = ("cte_max_m", "cte_rms_m", "solver_failures", "missed_approaches", "aborted_approaches", "replans")
BREAKPOINT_KEYS = ("kind", "name", "description", "objective", "theta_end_deg", "f_hz", "speed_m_s",
                   "fidelity", "vessel_config", "n_per_ray")


# --------------------------------------------------------------------------- distributions

DISTRIBUTIONS = {
    # name: (required keys, optional keys)
    "uniform": (("low", "high"), ()),
    "normal": (("mean", "std"), ("low", "high")),
    "loguniform": (("low", "high"), ()),
    "choice": (("values",), ("p",)),
}


@dataclass(frozen=True)
class Dist:
    """One random value of a spec: ``{dist: NAME, ...}``."""

    kind: str
    args: tuple[tuple[str, Any], ...]

    @classmethod
    def from_dict(cls, data: dict, where: str) -> Dist:
        kind = data["dist"]
        if kind not in DISTRIBUTIONS:
            raise ConfigError(f"{where}: unknown distribution {kind!r} (expected one of {', '.join(DISTRIBUTIONS)})")
        required, optional = DISTRIBUTIONS[kind]
        check_keys(data, f"{where} ({kind})", required=("dist",) + required, optional=optional)
        a = {k: v for k, v in data.items() if k != "dist"}
        if kind == "choice":
            values = a["values"]
            if not isinstance(values, list) or not values:
                raise ConfigError(f"{where}: 'values' must be a non-empty list, got {values!r}")
            if "p" in a:
                p = a["p"]
                if not isinstance(p, list) or len(p) != len(values):
                    raise ConfigError(f"{where}: 'p' must be a list of {len(values)} probabilities, got {p!r}")
                p = [number(x, f"{where}: p[{i}]", nonneg=True) for i, x in enumerate(p)]
                if abs(sum(p) - 1.0) > 1e-9:
                    raise ConfigError(f"{where}: the probabilities 'p' must sum to 1, got {sum(p):g}")
                a["p"] = p
            a["values"] = list(values)
        else:
            for k in a:
                a[k] = number(a[k], f"{where}.{k}", positive=(kind == "loguniform" or k == "std"))
            lo, hi = a.get("low"), a.get("high")
            if lo is not None and hi is not None and not lo < hi:
                raise ConfigError(f"{where}: 'low' ({lo:g}) must be less than 'high' ({hi:g})")
        return cls(kind, tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in a.items()))

    def sample(self, rng: np.random.Generator) -> Any:
        a = dict(self.args)
        if self.kind == "uniform":
            return float(rng.uniform(a["low"], a["high"]))
        if self.kind == "normal":
            x = float(rng.normal(a["mean"], a["std"]))
            return float(np.clip(x, a.get("low", -np.inf), a.get("high", np.inf)))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(a["low"]), math.log(a["high"]))))
        values = a["values"]
        i = int(rng.choice(len(values), p=a.get("p")))
        return values[i]


def parse_tree(value: Any, where: str) -> Any:
    """A spec value with every ``{dist: ...}`` mapping, at any depth, turned into a :class:`Dist`."""
    if isinstance(value, dict):
        if "dist" in value:
            return Dist.from_dict(value, where)
        return {k: parse_tree(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [parse_tree(v, f"{where}[{i}]") for i, v in enumerate(value)]
    return value


def sample_tree(tree: Any, rng: np.random.Generator, name: str, drawn: dict[str, Any]) -> Any:
    """Draw every :class:`Dist` in ``tree`` (depth first, in spec order); ``drawn[name.path] = value``."""
    if isinstance(tree, Dist):
        drawn[name] = tree.sample(rng)
        return drawn[name]
    if isinstance(tree, dict):
        return {k: sample_tree(v, rng, f"{name}.{k}", drawn) for k, v in tree.items()}
    if isinstance(tree, list):
        return [sample_tree(v, rng, f"{name}[{i}]", drawn) for i, v in enumerate(tree)]
    return tree


def run_rng(seed: int, run_id: int) -> np.random.Generator:
    """Run ``run_id``'s own generator: the same for a (seed, run_id) on any engine."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run_id,)))


# --------------------------------------------------------------------------- specs

@dataclass(frozen=True)
class Task:
    """One run, as shipped to a worker (plain data, picklable)."""

    run_id: int
    kind: str
    payload: dict
    drawn: dict = field(default_factory=dict)
    """The values drawn from the spec's distributions, by dotted name (``current.east``)."""


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign spec (see the module docstring)."""

    name: str
    kind: str
    runs: int
    seed: int
    raw: dict
    """The spec as read from YAML (what ``--resume`` compares)."""
    tasks: tuple[Task, ...]
    success: dict = field(default_factory=dict)
    course: str | None = None
    """The course file (kind scenarios), for the path plot."""

    def pending(self, done: Iterable[int]) -> list[Task]:
        done = set(done)
        return [t for t in self.tasks if t.run_id not in done]


def _resolve(path: str) -> Path:
    """A spec's file: as written from the current folder, else the shipped one it names."""
    return resolve(path)


def _as_list(value: Any, where: str, **checks: Any) -> list:
    values = value if isinstance(value, list) else [value]
    if not values:
        raise ConfigError(f"{where}: expected a number or a non-empty list, got {value!r}")
    return [number(v, f"{where}[{i}]" if isinstance(value, list) else where, **checks) for i, v in enumerate(values)]


def _scenario_tasks(data: dict, where: str) -> tuple[int, int, list[Task], dict, str]:

    check_keys(data, where, required=("course", "runs"), optional=CAMPAIGN_KEYS + SCENARIO_KEYS)
    runs = int(number(data["runs"], f"{where}: runs", integer=True, positive=True))
    seed = int(number(data.get("seed", 0), f"{where}: seed", integer=True, nonneg=True))
    success = data.get("success") or {}
    if not isinstance(success, dict):
        raise ConfigError(f"{where}: 'success' must be a mapping, got {success!r}")
    check_keys(success, f"{where}: success", required=(), optional=SUCCESS_KEYS)
    success = {k: number(v, f"{where}: success.{k}", nonneg=True) for k, v in success.items()}
    tree = {k: parse_tree(data[k], f"{where}: {k}") for k in SCENARIO_KEYS if k in data}
    if not isinstance(tree["course"], str):
        raise ConfigError(f"{where}: 'course' must be the path of a course file, got {data['course']!r}")
    course = _resolve(tree["course"])
    if not course.is_file():
        raise ConfigError(f"{where}: course {tree['course']!r}: no such file ({course})")
    load_course(course)
    for key in ("vessel_config", "mpc_config"):
        if isinstance(tree.get(key), str) and not _resolve(tree[key]).is_file():
            raise ConfigError(f"{where}: {key} {tree[key]!r}: no such file")
    tasks = []
    for i in range(runs):
        rng = run_rng(seed, i)
        scenario_seed = int(rng.integers(2 ** 31))
        drawn: dict[str, Any] = {}
        values = {k: sample_tree(v, rng, k, drawn) for k, v in tree.items()}
        values.update(seed=scenario_seed, run_id=i)
        try:
            sc = Scenario.from_dict(values, where=f"{where}: run {i}")
        except UserError:
            raise
        except (TypeError, AttributeError, ValueError) as exc:  # a wrongly shaped value Scenario did not expect
            raise ConfigError(f"{where}: run {i}: {' '.join(str(exc).split())}") from None
        tasks.append(Task(i, "scenarios", jsonable(sc.to_dict()), drawn))
    return runs, seed, tasks, success, tree["course"]


def _breakpoint_tasks(data: dict, where: str) -> list[Task]:

    check_keys(data, where, required=("theta_end_deg",), optional=BREAKPOINT_KEYS)
    objective = data.get("objective", "yaw-moment")
    if objective not in OBJECTIVES:
        raise ConfigError(f"{where}: objective {objective!r}: expected one of {', '.join(OBJECTIVES)}")
    fidelity = data.get("fidelity", "paper")
    if fidelity not in FIDELITIES:
        raise ConfigError(f"{where}: fidelity {fidelity!r}: expected one of {', '.join(FIDELITIES)}")
    vessel = data.get("vessel_config", "configs/knifebot.yaml")
    params = load_params(_resolve(str(vessel)))
    n_per_ray = int(number(data.get("n_per_ray", 8), f"{where}: n_per_ray", integer=True, positive=True))
    thetas = _as_list(data["theta_end_deg"], f"{where}: theta_end_deg")
    fs = _as_list(data.get("f_hz", 2.0), f"{where}: f_hz")
    speeds_raw = data.get("speed_m_s", "hover")
    speeds: list = []
    for i, s in enumerate(speeds_raw if isinstance(speeds_raw, list) else [speeds_raw]):
        if s in ("hover", "cruise"):
            speeds.append(s)
        else:
            at = f"{where}: speed_m_s[{i}]" if isinstance(speeds_raw, list) else f"{where}: speed_m_s"
            speeds.append(number(s, at))
    if not speeds:
        raise ConfigError(f"{where}: speed_m_s: expected a number, 'hover', 'cruise' or a non-empty list")
    if objective != "yaw-moment" and speeds != ["hover"]:
        raise ConfigError(f"{where}: speed_m_s applies to the yaw-moment objective only; {objective} "
                          f"uses the steady (u, v, r) balance")
    tasks = []
    for i, (theta, f, speed) in enumerate(itertools.product(thetas, fs, speeds)):
        flow = speed if isinstance(speed, str) else (speed, 0.0)
        try:
            check_request(params, math.radians(theta), f, objective, flow)
        except UserError as exc:
            raise ConfigError(f"{where}: grid point theta_end_deg = {theta:g}, f_hz = {f:g}: {exc}") from None
        payload = {"objective": objective, "theta_end_deg": theta, "f_hz": f, "speed_m_s": speed,
                   "fidelity": fidelity, "vessel_config": str(vessel), "n_per_ray": n_per_ray}
        tasks.append(Task(i, "breakpoint", payload, {"theta_end_deg": theta, "f_hz": f, "speed_m_s": speed}))
    return tasks


def spec_from_dict(data: dict, where: str = "spec", default_name: str = "campaign") -> CampaignSpec:
    """Check a spec and draw every run's scenario. Raises :class:`ConfigError` (one line) for a bad spec."""
    kind = data.get("kind", "scenarios")
    if kind not in KINDS:
        raise ConfigError(f"{where}: kind {kind!r}: expected one of {', '.join(KINDS)}")
    name = str(data.get("name", default_name))
    if kind == "scenarios":
        runs, seed, tasks, success, course = _scenario_tasks(data, where)
        return CampaignSpec(name, kind, runs, seed, data, tuple(tasks), success, course)
    tasks = _breakpoint_tasks(data, where)
    return CampaignSpec(name, kind, len(tasks), 0, data, tuple(tasks))


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and check a campaign spec.

    Parameters
    ----------
    path : path
        A spec file (``kind: scenarios`` or ``kind: breakpoint``), or a shipped spec by name.

    Returns
    -------
    CampaignSpec
        The runs, each drawn from ``(seed, run)`` only.
    """
    path = _resolve(str(path))
    return spec_from_dict(read_yaml(path), str(path), default_name=path.stem)


# --------------------------------------------------------------------------- one run (on a worker)

@functools.lru_cache(maxsize=4)
def _params(path: str):
    return load_params(_resolve(path))


def execute(task: Task) -> dict:
    """Run one task and return its record. Never raises: an error is recorded in the record."""
    t0 = time.perf_counter()
    try:
        if task.kind == "scenarios":
            record = run_scenario(task.payload)
        else:
            p = task.payload
            speed = p["speed_m_s"]
            flow = speed if isinstance(speed, str) else (speed, 0.0)
            res = optimise_breakpoint(_params(p["vessel_config"]), math.radians(p["theta_end_deg"]), p["f_hz"],
                                      p["objective"], flow, fidelity=p["fidelity"], n_per_ray=p["n_per_ray"])
            record = {**res.as_dict(), "speed_m_s": speed, "fidelity": p["fidelity"]}
    except Exception as exc:  # noqa: BLE001 -- one bad run must not end the campaign
        record = {"error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"}
        if task.kind == "scenarios":
            record.update(finished=False, seed=task.payload.get("seed"), scenario=task.payload)
    record["run_id"] = task.run_id
    record["drawn"] = task.drawn
    record["wall_s"] = time.perf_counter() - t0
    return jsonable(record)


# --------------------------------------------------------------------------- the results file

class ResultsLog:
    """``results.jsonl``: one whole JSON line per run, appended atomically and synced.

    Each record is written by one ``os.write`` of the whole line on a descriptor
    opened with ``O_APPEND``, then ``fsync``. A process killed mid-write can leave
    only a partial last line without its newline; :meth:`open` cuts it off.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.fd: int | None = None

    def read(self) -> list[dict]:
        """The complete records (a trailing partial line is ignored)."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        records = []
        for n, line in enumerate(data[:end].splitlines(), start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                raise UserError(f"{self.path}: line {n} is not a JSON record; the file was changed by hand?") from None
            if not isinstance(rec, dict) or "run_id" not in rec:
                raise UserError(f"{self.path}: line {n} has no run_id; not a kbctrl campaign record")
            records.append(rec)
        return records

    def open(self) -> ResultsLog:
        """Open for appending, first cutting off a partial last line left by a killed campaign."""
        if self.path.exists():
            size = self.path.stat().st_size
            with open(self.path, "rb") as fh:
                data = fh.read()
            end = data.rfind(b"\n") + 1
            if end < size:
                os.truncate(self.path, end)
        self.fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        return self

    def append(self, record: dict) -> None:
        assert self.fd is not None, "append() needs the log open (inside its with block)"
        line = (json.dumps(jsonable(record), separators=(",", ":"), allow_nan=False) + "\n").encode()
        view = memoryview(line)
        while view:  # a regular file takes the whole line in one write; loop only for safety
            view = view[os.write(self.fd, view):]
        os.fsync(self.fd)

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def unique_records(records: list[dict], spec: CampaignSpec) -> list[dict]:
    """The first record of each of the spec's runs, in run order."""
    wanted = {t.run_id for t in spec.tasks}
    seen: dict[int, dict] = {}
    for rec in records:
        rid = rec["run_id"]
        if rid in wanted and rid not in seen:
            seen[rid] = rec
    return [seen[k] for k in sorted(seen)]


# --------------------------------------------------------------------------- engines

def run_local(tasks: list[Task], workers: int, on_result: Callable[[dict], None]) -> None:
    """Run the tasks on ``workers`` local processes (in this process when 1)."""
    if workers == 1:
        for task in tasks:
            on_result(execute(task))
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(max_workers=workers)
    try:
        futures = [pool.submit(execute, t) for t in tasks]
        for fut in as_completed(futures):
            on_result(fut.result())
    except BaseException:
        # Killed or interrupted: drop the queued runs; the running ones end on their own, unrecorded.
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise UserError("the Dask engine needs dask.distributed: pip install 'kbctrl[cluster]' "
                        "(or pip install 'dask[distributed]')") from None
    return distributed


def dask_client(address: str | None = None, n_workers: int = 2):
    """A Dask client of the scheduler at ``address``, or of a new LocalCluster of ``n_workers`` processes.

    Returns (client, cluster); cluster is None for a remote scheduler. A remote
    cluster's workers need kbctrl installed and the repository's config and course
    files at the same paths (scenarios name their files relative to the repository).
    """
    distributed = _import_distributed()
    if address is None:
        cluster = distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=40)
        return distributed.Client(cluster), cluster
    try:
        return distributed.Client(address, timeout=10), None
    except (OSError, TimeoutError, ValueError) as exc:
        reason = " ".join(str(exc).split())
        raise UserError(f"--dask {address}: cannot connect to a Dask scheduler ({reason})") from None


def run_dask(tasks: list[Task], on_result: Callable[[dict], None], client) -> None:
    """Run the tasks on the Dask cluster of ``client``, handing each record over as it arrives."""
    distributed = _import_distributed()
    stamp = time.time_ns()
    futures = [client.submit(execute, t, pure=False, key=f"kbctrl-run-{t.run_id}-{stamp}") for t in tasks]
    try:
        for fut in distributed.as_completed(futures):
            on_result(fut.result())
            fut.release()
    finally:
        client.cancel(futures)


# --------------------------------------------------------------------------- summary

def stats(values: Iterable[float]) -> dict:
    """n, mean, min, max and the percentiles p5, p50, p95 of the finite values (None when there are none)."""
    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    out: dict[str, Any] = {"n": int(x.size)}
    for q in PERCENTILES:
        out[f"p{q}"] = float(np.percentile(x, q)) if x.size else None
    out.update(mean=float(x.mean()) if x.size else None, min=float(x.min()) if x.size else None,
               max=float(x.max()) if x.size else None)
    return out


def is_success(rec: dict, success: dict) -> bool:
    """Finished the course (all waypoints in time) without error, within the spec's optional limits."""
    if "error" in rec or not rec.get("finished"):
        return False
    for key, limit in success.items():
        if rec.get(key) is None or rec[key] > limit:
            return False
    return True


def summarise(spec: CampaignSpec, records: list[dict]) -> dict:
    """The campaign's figures from its records (``summary.json``).

    Cross-track figures are over every run that produced a result; time and energy
    over the successful runs only (an unfinished run's time is the time limit).
    """
    recs = unique_records(records, spec)
    errors = [r for r in recs if "error" in r]
    out: dict[str, Any] = {"campaign": spec.name, "kind": spec.kind, "runs_total": spec.runs,
                           "runs_recorded": len(recs), "runs_error": len(errors),
                           "errors": {str(r["run_id"]): r["error"] for r in errors}}
    ok = [r for r in recs if "error" not in r]
    if spec.kind == "breakpoint":
        out["xbr_opt_frac"] = stats(r["xbr_opt_frac"] for r in ok)
        out["value"] = stats(r["value"] for r in ok)
        out["unit"] = ok[0]["unit"] if ok else None
        out["grid"] = [{k: r.get(k) for k in ("run_id", "theta_end_deg", "f_hz", "speed_m_s", "xbr_opt_m",
                                              "xbr_opt_frac", "value", "best_ray_index", "best_ray_value")}
                       for r in ok]
        return out
    good = [r for r in recs if is_success(r, spec.success)]
    out.update({
        "seed": spec.seed, "course": spec.course, "success_criteria": {"finished": True, **spec.success},
        "fidelity": _one_or_all(t.payload.get("fidelity", "paper") for t in spec.tasks),
        "plant_fidelity": _one_or_all(t.payload.get("plant_fidelity") or t.payload.get("fidelity", "paper")
                                      for t in spec.tasks),
        "successes": len(good),
        "success_rate": len(good) / len(recs) if recs else None,
        "finished": sum(1 for r in ok if r.get("finished")),
        "cte_rms_m": stats(r["cte_rms_m"] for r in ok),
        "cte_max_m": stats(r["cte_max_m"] for r in ok),
        "time_s": stats(r["time_s"] for r in good),
        "energy_j": stats(r["energy_j"] for r in good),
        "solve_ms": {"median": stats(r["solve_ms"]["median"] for r in ok),
                     "p95": stats(r["solve_ms"]["p95"] for r in ok),
                     "p99": stats(r["solve_ms"]["p99"] for r in ok),
                     "max": max((r["solve_ms"]["max"] for r in ok), default=None)},
        "solver_failures": int(sum(r.get("solver_failures", 0) for r in ok)),
        "failed_runs": [r["run_id"] for r in recs if not is_success(r, spec.success)],
    })
    return out


def _one_or_all(values: Iterable[str]) -> str | list[str]:
    """The one value all runs share, or the sorted list of those drawn."""
    distinct = sorted(set(values))
    return distinct[0] if len(distinct) == 1 else distinct


# --------------------------------------------------------------------------- the campaign

class Progress:
    """Runs done of the campaign, failures and the time left."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.total, self.done, self.start_done = total, done, done
        self.bar = ProgressBar(enabled, interval_s=0.0)
        self.t0 = time.monotonic()
        self.failed = 0
        self.draw()

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += not ok
        self.draw()

    def draw(self) -> None:
        frac = self.done / self.total if self.total else 1.0
        rate = (self.done - self.start_done) / max(time.monotonic() - self.t0, 1e-9)
        eta = f"{(self.total - self.done) / rate:5.0f} s left" if rate > 0 else "      "
        self.bar.show(frac, f"{self.done}/{self.total} runs  {self.failed} failed  {eta}")

    def close(self) -> None:
        self.bar.close()


def prepare_out(spec: CampaignSpec, out: Path, resume: bool) -> list[dict]:
    """Check the output folder (before anything is written) and return the records already there."""
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    log = ResultsLog(out / RESULTS_FILE)
    if resume:
        if not (out / SPEC_FILE).is_file():
            raise UserError(f"--resume: {out} holds no campaign ({SPEC_FILE} missing)")
        import yaml
        if yaml.safe_load((out / SPEC_FILE).read_text()) != spec.raw:
            raise UserError(f"--resume: the spec differs from the one the campaign in {out} was started with "
                            f"({out / SPEC_FILE})")
        return log.read()
    if log.path.exists() and log.path.stat().st_size > 0:
        raise UserError(f"--out {out} already holds a campaign; add --resume to finish it, or choose another --out")
    return []


def run_campaign(spec: CampaignSpec, out: str | Path, spec_text: str | None = None, workers: int = 1,
                 dask: str | None = None, dask_local: bool = False, resume: bool = False,
                 progress: bool = False) -> dict:
    """Run the spec's runs not yet in ``out/results.jsonl``, then write the summary.

    Parameters
    ----------
    spec : CampaignSpec
    out : path
        The output folder (created).
    spec_text : str, optional
        The spec file's text, copied to ``out/spec.yaml`` (default: the spec as YAML).
    workers : int
        Local processes (1: in this process), or the LocalCluster's workers with ``dask_local``.
    dask : str, optional
        Address of a Dask scheduler (``tcp://HOST:8786``).
    dask_local : bool
        Start a Dask LocalCluster of ``workers`` processes.
    resume : bool
        Continue a campaign in ``out`` (required when it already has records).

    Returns
    -------
    dict
        The summary (also written to ``out/summary.json``).
    """
    import yaml

    out = Path(out)
    use_dask = dask is not None or dask_local
    if use_dask:
        _import_distributed()
    records = prepare_out(spec, out, resume)
    done = {r["run_id"] for r in unique_records(records, spec)}
    todo = spec.pending(done)
    client = cluster = None
    if use_dask and todo:  # connect before writing anything: a wrong address leaves no folder behind
        client, cluster = dask_client(dask, workers)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / SPEC_FILE).exists():
        atomic_write_text(out / SPEC_FILE, spec_text if spec_text is not None else yaml.safe_dump(spec.raw))
    log = ResultsLog(out / RESULTS_FILE).open()
    bar = Progress(spec.runs, len(done), progress)

    def on_result(rec: dict) -> None:
        log.append(rec)
        bar.update("error" not in rec and (spec.kind != "scenarios" or is_success(rec, spec.success)))

    def on_term(signum, frame):  # let the engines shut their workers down on SIGTERM
        raise SystemExit(128 + signum)

    old = signal.signal(signal.SIGTERM, on_term) if _main_thread() else None
    try:
        if client is not None:
            run_dask(todo, on_result, client)
        elif todo:
            run_local(todo, workers, on_result)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        log.close()
        bar.close()
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    records = ResultsLog(out / RESULTS_FILE).read()
    summary = summarise(spec, records)
    write_json(out / SUMMARY_FILE, summary)
    return summary


def _main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()
