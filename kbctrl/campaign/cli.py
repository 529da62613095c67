"""The ``python -m kbctrl.campaign`` command (also ``kbctrl campaign``).

Parse, call kbctrl.campaign.runner, print, write.
"""
from __future__ import annotations

import time
from pathlib import Path

import yaml

from kbctrl.campaign.runner import PERCENTILES, RESULTS_FILE, ResultsLog, run_campaign, spec_from_dict, unique_records
from kbctrl.errors import ArgumentParser, UserError
from kbctrl.io import write_json
from kbctrl.model.config import read_yaml
from kbctrl.model.dynamics import FIDELITIES
from kbctrl.options import add_outputs, check_writable
from kbctrl.resources import resolve_named


def parse_args(argv):
    ap = ArgumentParser(prog="python -m kbctrl.campaign", description=__doc__.splitlines()[0])
    ap.add_argument("--spec", type=Path, required=True, help="campaign spec (YAML), e.g. configs/campaigns/NAME.yaml")
    ap.add_argument("--workers", type=int, help="local processes, or LocalCluster workers with --dask-local "
                                                "(default 1 locally, 2 with --dask-local)")
    engine = ap.add_mutually_exclusive_group()
    engine.add_argument("--dask", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS (tcp://HOST:8786)")
    engine.add_argument("--dask-local", action="store_true", help="start a Dask LocalCluster on this machine")
    ap.add_argument("--config", type=Path, metavar="PATH",
                    help="vessel config for every run, in place of the spec's vessel_config")
    ap.add_argument("--course", type=Path, metavar="PATH",
                    help="course file for every run, in place of the spec's course (the spec's "
                         "acceptance_radius_m, where it sets one, still sets the circles)")
    ap.add_argument("--fidelity", choices=FIDELITIES,
                    help="the model for every run (the MPC's, and the plant's unless the spec names one), "
                         "in place of the spec's fidelity")
    add_outputs(ap)
    ap.add_argument("--resume", action="store_true", help="finish the campaign in --out without redoing a run")
    ap.add_argument("--no-plots", action="store_true",
                    help="no figures (the default; kept so that older command lines still run)")
    return ap.parse_args(argv)


def _default_out(name: str) -> Path:
    base = Path("runs") / "campaigns" / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"
    out, k = base, 1
    while out.exists():
        k += 1
        out = base.with_name(f"{base.name}-{k}")
    return out


def _fmt(st: dict, unit: str = "", digits: int = 3) -> str:
    if not st["n"]:
        return "n/a (no runs)"
    return " / ".join(f"{st[f'p{q}']:.{digits}f}" for q in PERCENTILES) + (f" {unit}" if unit else "")


def describe(summary: dict) -> str:
    """The summary for a person, a few lines."""
    s = summary
    head = f"kbctrl.campaign {s['campaign']} ({s['kind']}): {s['runs_recorded']}/{s['runs_total']} runs recorded"
    if s["runs_error"]:
        head += f", {s['runs_error']} raised an error (see summary.json 'errors')"
    if s["kind"] == "breakpoint":
        return "\n".join([head, f"  p5 / p50 / p95: x_br_opt / L_fin {_fmt(s['xbr_opt_frac'])}, "
                                f"value {_fmt(s['value'], s['unit'] or '', digits=5)}"])
    rate = "n/a" if s["success_rate"] is None else f"{100 * s['success_rate']:.0f} %"
    crit = ", ".join(f"{k} <= {v:g}" for k, v in s["success_criteria"].items() if k != "finished")
    sm = s["solve_ms"]
    if s["fidelity"] == s["plant_fidelity"]:
        head += f"; {s['fidelity']} fidelity"
    else:
        head += f"; MPC model {s['fidelity']}, plant {s['plant_fidelity']}"
    return "\n".join([
        head,
        f"  success {s['successes']}/{s['runs_recorded']} ({rate}; finished{', ' + crit if crit else ''}); "
        f"{s['finished']} finished; {s['solver_failures']} MPC steps with a solver failure",
        f"  p5 / p50 / p95: cross-track RMS {_fmt(s['cte_rms_m'], 'm')}, max {_fmt(s['cte_max_m'], 'm')}",
        f"    successful runs: time {_fmt(s['time_s'], 's', 1)}, energy {_fmt(s['energy_j'], 'J', 1)}",
        f"    MPC step, run medians {_fmt(sm['median'], 'ms', 2)}, run p99s {_fmt(sm['p99'], 'ms', 2)}"
        + (f"; max {sm['max']:.2f} ms" if sm["max"] is not None else "")])


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    if args.resume and args.out is None:
        raise UserError("--resume needs --out, the folder of the campaign to finish")
    if args.plot and args.no_plots:
        raise UserError("--plot and --no-plots contradict each other")
    check_writable(args.out, "--out", folder=True)
    check_writable(args.json, "--json")
    args.spec = resolve_named(args.spec, "campaign")
    data = read_yaml(args.spec)
    overrides = {k: v for k, v in (("vessel_config", str(args.config) if args.config else None),
                                   ("course", str(args.course) if args.course else None),
                                   ("fidelity", args.fidelity)) if v is not None}
    spec = spec_from_dict({**data, **overrides}, str(args.spec), default_name=args.spec.stem)
    spec_text = args.spec.read_text()
    if overrides:
        spec_text += "\n# command-line overrides\n" + yaml.safe_dump(overrides, sort_keys=True)
    workers = args.workers or (2 if args.dask_local else 1)
    out = args.out or _default_out(spec.name)
    summary = run_campaign(spec, out, spec_text, workers=workers, dask=args.dask, dask_local=args.dask_local,
                           resume=args.resume, progress=not args.quiet)
    if args.plot:
        from kbctrl.plots.campaign import plot_campaign
        records = unique_records(ResultsLog(Path(out) / RESULTS_FILE).read(), spec)
        summary["plots"] = [p.name for p in plot_campaign(spec, records, Path(out))]
    if args.json:
        write_json(args.json, summary)
    if not args.quiet:
        print(describe(summary))
        print(f"  wrote {out}")
    return 0
