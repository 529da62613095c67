"""``python -m kbctrl.identify``: fit the model's coefficients to a robot's logged runs (also ``kbctrl identify``).

Fit: ``--log A.csv [--log B.csv ...] --fit c_t,c_d_surge,...`` (and/or ``--tow``,
``--thrust``), validated ``--horizon-s`` ahead on ``--validate`` logs. Prints the fitted
values with their 95 % intervals and what the data cannot separate; ``--json`` writes
the report, ``--out`` the fitted vessel config (every command takes it as --config),
``--plot DIR`` the figures.

Design: ``--design --duration-s 300 --out inputs.csv [--fit ...]`` writes an input
schedule to run on the robot, with the intervals a fit of its log is predicted to give.

Every input is checked before anything is computed: a bad log (a missing column, a time
that does not increase, a NaN, too short) is one line and exit status 2.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from kbctrl.errors import ArgumentParser, UserError
from kbctrl.identify.fit import FitSettings, Identification, fit_logs, parse_fit_keys
from kbctrl.identify.logs import load_bench, load_log, parse_columns
from kbctrl.options import add_config, add_fidelity, check_writable

DESIGN_KEYS = "c_t,c_d_surge,c_dc,l_te"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = ArgumentParser(prog="python -m kbctrl.identify", description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, action="append", default=[], metavar="CSV",
                    help="a logged run (t_s, x_m, y_m, psi_rad, f_hz, x_br_m, alpha_rad); repeat for more")
    ap.add_argument("--fit", metavar="KEYS",
                    help=f"config keys to fit, comma-separated (design default: {DESIGN_KEYS})")
    add_config(ap)
    add_fidelity(ap, "model fidelity of the fit; default paper")
    ap.add_argument("--validate", type=Path, action="append", default=[], metavar="CSV",
                    help="a log not used in the fit, to validate the prediction on; repeat for more")
    ap.add_argument("--horizon-s", type=float, default=10.0, help="validation prediction horizon in s; default 10")
    ap.add_argument("--tow", type=Path, metavar="CSV", help="towing-tank data: speed_m_s, force_n (drag)")
    ap.add_argument("--thrust", type=Path, metavar="CSV",
                    help="thrust-stand data: f_hz, wavelength_m, speed_m_s, force_n (net surge force)")
    ap.add_argument("--columns", metavar="MAP", help="the logs' column names, e.g. t_s=time,psi_rad=yaw")
    ap.add_argument("--interval-s", type=float, default=FitSettings.interval_s,
                    help=f"shooting interval in s; default {FitSettings.interval_s:g}")
    ap.add_argument("--noise-position-m", type=float, metavar="M",
                    help="position noise (standard deviation); default: estimated from the residuals")
    ap.add_argument("--noise-heading-deg", type=float, metavar="DEG",
                    help="heading noise (standard deviation); default: estimated from the residuals")
    ap.add_argument("--design", action="store_true", help="write an input schedule for an experiment instead")
    ap.add_argument("--duration-s", type=float, default=300.0, help="design: length of the run in s; default 300")
    ap.add_argument("--rate-hz", type=float, default=10.0, help="design: the log's sample rate; default 10")
    ap.add_argument("--seed", type=int, default=0, help="design: the first candidate schedule's seed; default 0")
    ap.add_argument("--out", type=Path, metavar="FILE",
                    help="fit: the fitted vessel config (YAML); design: the input schedule (CSV)")
    ap.add_argument("--json", type=Path, metavar="PATH", help="write the report (JSON) here")
    ap.add_argument("--plot", type=Path, metavar="DIR", help="write the figures into DIR")
    ap.add_argument("--quiet", action="store_true", help="no printed summary")
    return ap.parse_args(argv)


def _positive(option: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UserError(f"{option} must be a positive number, got {value:g}")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    check_writable(args.out, "--out")
    check_writable(args.json, "--json")
    check_writable(args.plot, "--plot", folder=True)
    for option in ("horizon_s", "interval_s", "noise_position_m", "noise_heading_deg", "duration_s", "rate_hz"):
        _positive("--" + option.replace("_", "-"), getattr(args, option))
    from kbctrl.model.params import load_params
    params = load_params(args.config)
    if args.design:
        if args.log or args.validate or args.tow or args.thrust:
            raise UserError("--design writes a schedule for a new experiment; it takes no --log, --validate, "
                            "--tow or --thrust")
        return _design(args, params)
    if not (args.log or args.tow or args.thrust):
        raise UserError("nothing to fit: give --log (one or more), --tow or --thrust")
    if not args.fit:
        raise UserError("--fit: name the config keys to fit, e.g. --fit c_t,c_d_surge")
    keys = parse_fit_keys(args.fit, args.fidelity)
    columns = parse_columns(args.columns)
    logs = [load_log(p, params, columns) for p in args.log]
    checks = [load_log(p, params, columns) for p in args.validate]
    tow = load_bench(args.tow, "tow") if args.tow else None
    thrust = load_bench(args.thrust, "thrust") if args.thrust else None
    if checks and min(lg.duration_s for lg in checks) <= args.interval_s + args.horizon_s:
        short = min(checks, key=lambda lg: lg.duration_s)
        raise UserError(f"--validate {short.name}: {short.duration_s:.3g} s is too short to predict "
                        f"{args.horizon_s:g} s ahead after {args.interval_s:g} s of data")
    settings = FitSettings(interval_s=args.interval_s, position_noise_m=args.noise_position_m,
                           heading_noise_deg=args.noise_heading_deg)

    result = fit_logs(params, keys, logs, args.fidelity, tow, thrust, settings)
    validation = None
    if checks:
        from kbctrl.identify.validate import validate_prediction
        noise = {"x": result.noise["x_m"], "y": result.noise["y_m"], "psi": math.radians(result.noise["psi_deg"])} \
            if "x_m" in result.noise else None
        validation = validate_prediction(result.params, checks, args.fidelity, args.horizon_s, args.interval_s,
                                         noise=noise)
        result.validation = {k: v for k, v in validation.items() if k != "predictions"}
    report = result.report()
    report["config"] = str(args.config)
    if args.json:
        from kbctrl.io import write_json
        write_json(args.json, report)
    if args.out:
        from kbctrl.identify.fitted import write_fitted_config
        write_fitted_config(result, args.config, args.out)
    if args.plot:
        from kbctrl.plots.identify import plot_identification
        plot_identification(result, args.plot, validation)
    if not args.quiet:
        print(describe(result))
        written = [str(p) for p in (args.out, args.json, args.plot) if p]
        if written:
            print(f"  wrote {', '.join(written)}")
    return 0


def describe(result: Identification) -> str:
    """The fit as a person reads it: a table of the coefficients, what is not identifiable, residuals."""
    data = ", ".join(result.logs + result.bench)
    lines = [f"kbctrl.identify ({result.fidelity} fidelity) from {data}: "
             f"{'converged' if result.converged else 'NOT converged'} in {result.iterations} iterations, "
             f"{result.wall_s:.1f} s",
             f"  {'key':<10} {'initial':>10} {'fitted':>10} {'std':>9} {'95 % interval':>23}"]
    for k in result.keys:
        sd, ci = result.std[k], result.ci95[k]
        lines.append(f"  {k:<10} {result.initial[k]:>10.5g} {result.values[k]:>10.5g} "
                     + (f"{sd:>9.3g} {f'[{ci[0]:.5g}, {ci[1]:.5g}]':>23}" if sd is not None and ci is not None
                        else f"{'-':>9} {'not identifiable':>23}"))
    lines.append("  identifiable: " + ("yes" if result.identifiable else "NO"))
    for d in result.unidentifiable:
        lines.append(f"    {d.kind}: {d.text}")
    rms = ", ".join(f"{k} {v:.4g}" for k, v in result.residual_rms.items())
    lines.append(f"  residual RMS: {rms}")
    if result.validation:
        fp = result.validation["fit_percent"]
        lines.append(f"  validation, {result.validation['horizon_s']:g} s ahead on "
                     f"{', '.join(result.validation['logs'])}: fit x {fp['x']:.1f} %, y {fp['y']:.1f} %, "
                     f"psi {fp['psi']:.1f} %")
    return "\n".join(lines)


def _design(args: argparse.Namespace, params) -> int:
    from kbctrl.identify.design import design_experiment
    keys = parse_fit_keys(args.fit or DESIGN_KEYS, args.fidelity)
    design = design_experiment(params, keys, args.duration_s, args.fidelity,
                               position_noise_m=args.noise_position_m or 0.01,
                               heading_noise_deg=args.noise_heading_deg or 0.5, rate_hz=args.rate_hz,
                               seed=args.seed, interval_s=args.interval_s)
    if args.out:
        design.to_csv(args.out)
    if args.json:
        design.to_json(args.json)
    if args.quiet:
        return 0
    pred = design.predicted
    print(f"kbctrl.identify --design ({design.fidelity} fidelity): {len(design.schedule.times_s)} manoeuvres over "
          f"{design.duration_s:g} s (seed {design.seed}), logged at {design.rate_hz:g} Hz with "
          f"{design.noise['x_m']:g} m and {design.noise['psi_deg']:g} deg noise; the path stays within "
          f"{design.extent_m:.1f} m of its start")
    print(f"  {'key':<10} {'config':>10} {'predicted std':>14} {'95 % interval':>23}")
    for k in pred.keys:
        sd, ci = pred.std[k], pred.ci95[k]
        print(f"  {k:<10} {pred.values[k]:>10.5g} "
              + (f"{sd:>14.3g} {f'[{ci[0]:.5g}, {ci[1]:.5g}]':>23}" if sd is not None and ci is not None
                 else f"{'-':>14} {'not identifiable':>23}"))
    print("  identifiable: " + ("yes" if pred.identifiable else "NO"))
    for d in pred.unidentifiable:
        print(f"    {d.kind}: {d.text}")
    if args.out:
        print(f"  wrote {args.out}")
    return 0
