"""``quadlink identify LOG``: identify the ESC+motor Hammerstein model (seed 000 §1.3) from a thrust-stand log.

Readable report by default; ``--json`` prints one JSON object (last stdout line); ``--out motor.toml``
writes a ``[motor]`` table for ``sitl.motors.MotorModel.from_dict`` / airframe files; ``--plot fit.png``.
Exit 0 ok, 1 the identified model fails its check (nothing written), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="identify the ESC+motor model from a thrust-stand log")
    p.add_argument("log", help="thrust-stand log: Tyto/RCbenchmark CSV, plain CSV or quadlink MCAP")
    p.add_argument("--format", default="auto", choices=["auto", "tyto", "plain", "mcap"])
    p.add_argument("--input-unit", choices=["us", "dshot", "percent"], help="ESC command unit when the header has none")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, help="write the model as a [motor] TOML table (poly in µs)")
    p.add_argument("--plot", type=Path, help="write a PNG with the fit")
    p.add_argument("--validate-fraction", type=float, default=0.2, help="last part held out (default 0.2)")
    p.add_argument("--mass-kg", type=float, help="vehicle mass for the hover command")
    p.add_argument("--rotors", type=int, default=4, help="rotor count for the hover command (default 4)")
    p.add_argument("--pwm-min", type=float, help="ESC PWM min [µs] (default 1000 or the lowest command)")
    p.add_argument("--pwm-max", type=float, help="ESC PWM max [µs] (default the highest command)")
    p.add_argument("--tau-s", type=float, help="time constant to export when the log cannot identify it")
    p.add_argument("--tau-down-s", type=float, help="spin-down time constant to export (with --tau-s)")
    p.add_argument("--align-to", type=Path, help="command log (thrust-stand run MCAP) to align this CSV to")
    p.add_argument("--no-core", action="store_true", help="skip the seed-core-only comparison fit")
    p.set_defaults(func=run)


def _fmt(v, unit="", scale=1.0, nd=4):
    return "n/a" if v is None else f"{v * scale:.{nd}g}{unit}"


def run(args: argparse.Namespace) -> int:
    from calibration.export import export_model, motor_toml, report_dict
    from calibration.fit import FitOptions, identify
    from calibration.readers import RecordError, read_log
    from calibration.units import UnitError
    from calibration.validate import validate
    from quadlink.cli.main import UsageError

    if not Path(args.log).exists():
        raise UsageError(f"{args.log}: no such file")
    if args.rotors < 1:
        raise UsageError("--rotors must be >= 1")
    if args.mass_kg is not None and args.mass_kg <= 0:
        raise UsageError("--mass-kg must be > 0")
    try:
        if args.align_to is not None:
            from calibration.align import align_record

            rec = read_log(args.log, args.format, args.input_unit, require_command=False)
            rec, lag = align_record(rec, args.align_to)
            rec.notes.append(f"aligned to {args.align_to} (stand time + {lag:.4f} s = command-log time)")
        else:
            rec = read_log(args.log, args.format, args.input_unit)
        opts = FitOptions(validate_fraction=args.validate_fraction, pwm_min_us=args.pwm_min, pwm_max_us=args.pwm_max,
                          compare_core=not args.no_core)
        ident = identify(rec, opts)
    except (RecordError, UnitError) as exc:
        raise UsageError(str(exc)) from None
    val = validate(ident)
    rep = report_dict(ident, val, args.mass_kg, args.rotors, args.tau_s, args.tau_down_s)
    rc = 0
    if args.out is not None:
        try:
            model = export_model(ident, args.tau_s, args.tau_down_s)
        except ValueError as exc:
            raise UsageError(f"--out: {exc}") from None
        problems = model.check()
        if problems:
            print(f"quadlink identify: model not written: {problems[0]}", file=sys.stderr)
            rc = 1
        else:
            args.out.write_text(motor_toml(model, Path(rec.source).name))
            rep["written"] = str(args.out)
    if args.plot is not None:
        from calibration.plot import plot_identification

        plot_identification(ident, val, args.plot)
        rep["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(rep))
        return rc
    u = rec.input_unit
    print(f"{Path(rec.source).name}: {rep['rows']} rows, {rep['thrust_samples']} thrust samples, command in {u}")
    print(f"  static curve   poly [p3,p2,p1,p0] ({u}) = [{', '.join(f'{p:.6g}' for p in rep['poly'])}]")
    print(f"                 poly (µs)         = [{', '.join(f'{p:.6g}' for p in rep['poly_us'])}]")
    print(f"  spin threshold {rep['spin_threshold_us']:.1f} µs ({rep['spin_threshold']:.1f} {u}), "
          f"range {rep['pwm_min_us']:.0f}..{rep['pwm_max_us']:.0f} µs")
    se = rep["se"]
    print(f"  seed core      a0 = 1, a1 = {_fmt(rep['a1'])}, b0 = {_fmt(rep['b0'])} at Ts = "
          f"{rep['sample_time_s'] * 1e3:.2f} ms; τ = {_fmt(rep['time_constant_s'], ' ms', 1e3)} "
          f"± {_fmt(se['time_constant_s'], ' ms', 1e3, 2)}")
    print(f"  extensions     τ_down = {_fmt(rep['time_constant_down_s'], ' ms', 1e3)}, dead time = "
          f"{_fmt(rep['dead_time_s'], ' ms', 1e3)} (spin-down {_fmt(rep['dead_time_down_s'], ' ms', 1e3)}), "
          f"tare = {rep['thrust_offset_n']:.4g} N")
    print(f"  torque         γ = {_fmt(rep['gamma'])} N·m/N ± {_fmt(se['gamma'], '', 1, 2)}")
    f = rep["fit"]
    print(f"  fit            NRMSE {_fmt(f['nrmse'])}, R² {_fmt(f['r2'], '', 1, 5)}; validation NRMSE "
          f"{_fmt(f['validation_nrmse'])}, R² {_fmt(f['validation_r2'], '', 1, 5)}; max plateau error "
          f"{_fmt(f['max_plateau_error_pct_of_max'], ' %', 1, 3)} of max")
    core = rep["extensions"]["core_only_fit"]
    if core:
        print(f"  seed core only τ = {core['time_constant_s'] * 1e3:.2f} ms, NRMSE {_fmt(core['nrmse'])}, "
              f"validation {_fmt(core['validation_nrmse'])}")
    sa = rep["step_analysis"]
    if sa["n_up"] or sa["n_down"]:
        print(f"  step analysis  {sa['n_up']} up: τ {_fmt(sa['time_constant_up_s'], ' ms', 1e3, 3)}, "
              f"delay {_fmt(sa['dead_time_up_s'], ' ms', 1e3, 3)}; {sa['n_down']} down: τ "
              f"{_fmt(sa['time_constant_down_s'], ' ms', 1e3, 3)}, delay {_fmt(sa['dead_time_down_s'], ' ms', 1e3, 3)}")
    if rec.author_summary:
        print(f"  authors' fits  {rec.author_summary}")
    ex = rep["exports"]
    if ex:
        print(f"  PX4            THR_MDL_FAC {ex['THR_MDL_FAC']}, PWM_MAIN_MIN/MAX {ex['PWM_MAIN_MIN']}/"
              f"{ex['PWM_MAIN_MAX']}")
        print(f"  ArduPilot      MOT_THST_EXPO {ex['MOT_THST_EXPO']}, MOT_PWM_MIN/MAX {ex['MOT_PWM_MIN']}/"
              f"{ex['MOT_PWM_MAX']}, MOT_SPIN_MIN {ex['MOT_SPIN_MIN']}")
        if ex["hover"]:
            h = ex["hover"]
            print(f"  hover          {h['thrust_per_rotor_n']:.3f} N/rotor -> {h['cmd_us']:.1f} µs "
                  f"({h['cmd_normalized']:.3f} normalized){'' if h['reachable'] else '  NOT REACHABLE'}")
    for w in rep["warnings"]:
        print(f"  warning: {w}")
    if "written" in rep:
        print(f"  wrote {rep['written']}")
    return rc
