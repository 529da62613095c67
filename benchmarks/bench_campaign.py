"""Benchmark: campaign throughput on 1 and 2 local processes and a 2-worker Dask LocalCluster.

Workload 1: RUNS closed-loop MPC runs of the square course (configs/paths/square.yaml,
the whole course, ~200 s of vessel time, ~800 MPC steps each) with the thrust
coefficient drawn +-20 %. Each engine runs the same campaign REPEATS times into a fresh
folder; printed are the median wall time (including starting the processes or the
cluster, and writing results.jsonl, without plots) and runs per second.

Workload 2: the dispatch cost per run, from a 45-point breaking-point sweep whose
optimisations take a few milliseconds each, so the time is almost all engine.

The machine's cores are shared: 2 workers cannot be faster than the cores that are free.
"""
import os
import statistics
import tempfile
import time
from pathlib import Path

from kbctrl.campaign.runner import load_spec, run_campaign, spec_from_dict

from _timing import no_options  # noqa: E402

RUNS = 6
REPEATS = 3
REPO = Path(__file__).resolve().parent.parent

square = spec_from_dict({"name": "bench", "course": "configs/paths/square.yaml", "runs": RUNS, "seed": 1,
                         "plant_scale": {"c_t": {"dist": "uniform", "low": 0.8, "high": 1.2}}}, "bench")
sweep = load_spec(REPO / "configs" / "campaigns" / "breakpoint_sweep.yaml")
ENGINES = [("local, 1 worker (in process)", dict(workers=1)),
           ("local, 2 processes", dict(workers=2)),
           ("Dask LocalCluster, 2 workers", dict(workers=2, dask_local=True))]


def median_s(spec, kw, repeats=REPEATS):
    times = []
    for _ in range(repeats):
        out = Path(tempfile.mkdtemp(prefix="kbctrl-bench-campaign-")) / "out"
        t0 = time.perf_counter()
        summary = run_campaign(spec, out, **kw)
        times.append(time.perf_counter() - t0)
        assert summary["runs_recorded"] == spec.runs and summary["runs_error"] == 0, summary["errors"]
    return statistics.median(times)


def main():
    no_options(__doc__)
    # Warm the code-generation cache (~/.cache/kbctrl) so no engine pays for gcc.
    run_campaign(spec_from_dict({"course": "configs/paths/uturn.yaml", "runs": 1, "t_max_s": 2.0}, "warm"),
                 Path(tempfile.mkdtemp()) / "out")

    print(f"cores: {os.cpu_count()}; medians of {REPEATS} campaigns each")
    print(f"{'engine':32s} {'square x ' + str(RUNS) + ' [s]':>16s} {'runs/s':>8s} "
          f"{'sweep x ' + str(sweep.runs) + ' [s]':>16s} {'ms/run':>8s}")
    rows = {}
    for name, kw in ENGINES:
        t_sq = median_s(square, kw)
        t_bp = median_s(sweep, kw)
        rows[name] = (t_sq, t_bp)
        print(f"{name:32s} {t_sq:16.2f} {RUNS / t_sq:8.2f} {t_bp:16.2f} {1e3 * t_bp / sweep.runs:8.1f}")

    local2, dask2 = rows["local, 2 processes"], rows["Dask LocalCluster, 2 workers"]
    print(f"Dask overhead against 2 local processes: square campaign {dask2[0] - local2[0]:+.2f} s "
          f"({100 * (dask2[0] / local2[0] - 1):+.0f} %, {(dask2[0] - local2[0]) / RUNS:+.2f} s per run); "
          f"sweep {dask2[1] - local2[1]:+.2f} s ({1e3 * (dask2[1] - local2[1]) / sweep.runs:+.1f} ms per run)")
    t0 = time.perf_counter()
    import distributed

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster):
        t_start = time.perf_counter() - t0
    t_both = time.perf_counter() - t0  # after the with: the cluster is closed
    print(f"of which starting a 2-worker LocalCluster: {t_start:.2f} s (and stopping it: {t_both - t_start:.2f} s)")


if __name__ == "__main__":  # Dask's worker processes import this file: run only once
    main()
