"""``quadlink batch``: a scenario flown many times with randomized airframes, in parallel; summary table.

    quadlink batch --scenario hover --runs 32 --jobs 2 --mass-pct 15 --motor-spread-pct 5 --json

The plant flies the perturbed airframe, the controller the nominal one (see ``quadlink.gcs.batch``).
Exit 0 when no run crashed (or at most ``--max-crashes``), 1 otherwise, 2 bad usage.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    from quadlink.sim.scenarios import SCENARIOS

    p = sub.add_parser("batch", help="fly a scenario many times with randomized mass/inertia/motors/noise (parallel)")
    p.add_argument("--scenario", default="hover", choices=sorted(SCENARIOS))
    p.add_argument("--runs", type=int, default=16, help="number of runs (default 16)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: CPU count)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds per run (default: per scenario)")
    p.add_argument("--seed", type=int, default=0, help="batch seed (draws every run's parameters and seed)")
    p.add_argument("--mass-pct", type=float, default=10.0, help="mass spread ± [%%] (default 10)")
    p.add_argument("--inertia-pct", type=float, default=10.0, help="inertia spread per axis ± [%%] (default 10)")
    p.add_argument("--motor-spread-pct", type=float, default=5.0,
                   help="thrust_scale spread per rotor ± [%%] (default 5)")
    p.add_argument("--noise-scale", type=float, default=1.0,
                   help="sensor noise scale drawn between 1 and this (default 1 = nominal noise)")
    p.add_argument("--controller", default="lqr", choices=["lqr", "pd", "pid"])
    p.add_argument("--estimator", default="ekf")
    p.add_argument("--airframe", default="quad_x_450", help="built-in airframe name or TOML path")
    p.add_argument("--physics-hz", type=float, default=1000.0)
    p.add_argument("--control-hz", type=float, default=250.0)
    p.add_argument("--max-crashes", type=int, default=0, help="exit 1 when more runs crash (default 0)")
    p.add_argument("--runs-out", metavar="JSONL", help="write every run's metrics and parameters here")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object (last line)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from quadlink.cli.main import UsageError
    from quadlink.gcs.batch import Perturbation, draw_specs, format_summary, run_batch, summarize
    from quadlink.gcs.progress import Progress
    from sitl.airframe import AirframeError, load_airframe

    if args.runs < 1:
        raise UsageError("--runs must be >= 1")
    if args.jobs is not None and args.jobs < 1:
        raise UsageError("--jobs must be >= 1")
    if args.duration is not None and args.duration <= 0:
        raise UsageError("--duration must be > 0")
    try:
        af = load_airframe(args.airframe)
        pert = Perturbation(args.mass_pct, args.inertia_pct, args.motor_spread_pct, args.noise_scale)
    except (AirframeError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    specs = draw_specs(args.runs, af.n_rotors, pert, args.seed)
    crashes = 0
    with Progress(len(specs), f"batch {args.scenario}") as bar:
        def done(r: dict) -> None:
            nonlocal crashes
            crashes += bool(r.get("crashed"))
            bar.label = f"batch {args.scenario}  crashes {crashes}"
            bar.update()

        results = run_batch(specs, airframe=args.airframe, scenario=args.scenario, controller=args.controller,
                            estimator=args.estimator, duration_s=args.duration, physics_hz=args.physics_hz,
                            control_hz=args.control_hz, jobs=args.jobs, on_done=done)
    summary = summarize(results)
    summary.update(scenario=args.scenario, seed=args.seed, perturbation=dataclasses.asdict(pert), airframe=af.name,
                   jobs=args.jobs or os.cpu_count())
    if args.runs_out:
        with open(args.runs_out, "w") as fh:
            for r in results:
                fh.write(json.dumps(r, default=float) + "\n")
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        print(f"quadlink batch: {args.runs} runs of {args.scenario}, airframe {af.name} (mass ±{args.mass_pct:g} %, "
              f"inertia ±{args.inertia_pct:g} %, motors ±{args.motor_spread_pct:g} %, noise x1..{args.noise_scale:g})")
        print(format_summary(summary))
    for r in results:
        if "error" in r:
            print(f"run {r['spec']['index']}: {r['error']}", file=sys.stderr)
    return 1 if summary["crashes"] > args.max_crashes or summary["errors"] else 0
