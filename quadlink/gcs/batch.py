"""``quadlink batch``: one scenario flown many times with randomized airframes and seeds, in parallel.

Each run draws (from one ``numpy`` generator seeded with the batch seed, so a batch is reproducible):
mass factor 1 ± U(mass_pct), one inertia factor per axis 1 ± U(inertia_pct), one thrust_scale factor
per rotor 1 ± U(motor_spread_pct), a sensor noise scale U(min(1, s), max(1, s)) applied to the IMU
noise densities, the rangefinder and barometer noise, and a sensor/turbulence seed. The PLANT flies the
perturbed airframe (``dataclasses.replace`` on the loaded one, ``ClosedLoop(true_airframe=...)``); the
estimator and controller keep the nominal one, as on a real vehicle whose model is only approximately
known. Runs go to a ``ProcessPoolExecutor`` (``jobs`` workers, one BLAS thread each).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np

#: Sensor noise keys scaled by the noise factor (sensor table -> keys).
NOISE_KEYS: dict[str, tuple[str, ...]] = {
    "imu": ("gyro_noise_density_rad_s_rthz", "accel_noise_density_m_s2_rthz"),
    "rangefinder": ("noise_sigma_m", "noise_sigma_rel"),
    "baro": ("pressure_noise_pa",),
}


@dataclasses.dataclass(frozen=True)
class Perturbation:
    """Spreads of the randomized parameters (percent, uniform ±) and the noise scale bound."""

    mass_pct: float = 10.0
    inertia_pct: float = 10.0
    motor_spread_pct: float = 5.0
    noise_scale: float = 1.0

    def __post_init__(self) -> None:
        for k in ("mass_pct", "inertia_pct", "motor_spread_pct"):
            v = getattr(self, k)
            if not (math.isfinite(v) and 0 <= v < 100):
                raise ValueError(f"{k} must be in [0, 100), got {v}")
        if not (math.isfinite(self.noise_scale) and self.noise_scale > 0):
            raise ValueError(f"noise_scale must be > 0, got {self.noise_scale}")


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of a batch: what the plant flies and the seed."""

    index: int
    seed: int
    mass_factor: float
    inertia_factors: tuple[float, float, float]
    thrust_factors: tuple[float, ...]
    noise_scale: float


def draw_specs(n_runs: int, n_rotors: int, pert: Perturbation, seed: int = 0) -> list[RunSpec]:
    """``n_runs`` reproducible run specifications (same ``seed`` -> same specs)."""
    rng = np.random.default_rng(seed)
    lo, hi = min(1.0, pert.noise_scale), max(1.0, pert.noise_scale)
    out = []
    for i in range(n_runs):
        u = rng.uniform(-1.0, 1.0, 4 + n_rotors)
        out.append(RunSpec(
            index=i,
            seed=int(rng.integers(0, 2**31 - 1)),
            mass_factor=float(1.0 + u[0] * pert.mass_pct / 100),
            inertia_factors=tuple(float(1.0 + x * pert.inertia_pct / 100) for x in u[1:4]),
            thrust_factors=tuple(float(1.0 + x * pert.motor_spread_pct / 100) for x in u[4:]),
            noise_scale=float(rng.uniform(lo, hi)),
        ))
    return out


def _noise_defaults(sensor: str) -> dict[str, float]:
    from sitl.sensors.baro import BaroConfig
    from sitl.sensors.imu import ImuConfig
    from sitl.sensors.rangefinder import RangefinderConfig

    cfg = {"imu": ImuConfig, "rangefinder": RangefinderConfig, "baro": BaroConfig}[sensor]()
    return {k: float(getattr(cfg, k)) for k in NOISE_KEYS[sensor]}


def perturb_airframe(af: Any, spec: RunSpec, base_mass_factor: float = 1.0) -> Any:
    """The plant's airframe for ``spec``: mass, inertia (J_ij·sqrt(f_i f_j), stays symmetric positive
    definite), per-rotor thrust_scale and scaled sensor noise; everything else as ``af``."""
    f = np.sqrt(np.asarray(spec.inertia_factors, dtype=float))
    inertia = np.asarray(af.inertia_kg_m2, dtype=float) * np.outer(f, f)
    thrust = np.asarray(af.thrust_scale, dtype=float) * np.asarray(spec.thrust_factors, dtype=float)
    sensors = {k: dict(v) for k, v in (af.sensors or {}).items()}
    if spec.noise_scale != 1.0:
        for name in NOISE_KEYS:
            tbl = sensors.setdefault(name, {})
            for k, default in _noise_defaults(name).items():
                tbl[k] = float(tbl.get(k, default)) * spec.noise_scale
    return dataclasses.replace(af, mass_kg=float(af.mass_kg * base_mass_factor * spec.mass_factor),
                               inertia_kg_m2=inertia, thrust_scale=thrust, sensors=sensors)


def run_one(job: dict) -> dict:
    """Fly one run (in a worker process): ``job`` has airframe, scenario, controller, estimator,
    duration_s, physics_hz, control_hz and ``spec`` (a RunSpec as dict). Returns the run's metrics
    with its spec; an exception becomes ``{"error": ...}`` (counted, never a crash of the batch)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    spec = RunSpec(**{**job["spec"], "inertia_factors": tuple(job["spec"]["inertia_factors"]),
                      "thrust_factors": tuple(job["spec"]["thrust_factors"])})
    try:
        from threadpoolctl import threadpool_limits

        from quadlink.sim.runner import ClosedLoop
        from quadlink.sim.scenarios import make_scenario
        from sitl.airframe import load_airframe

        with threadpool_limits(1):
            nominal = load_airframe(job["airframe"])
            sc = make_scenario(job["scenario"])
            true_af = perturb_airframe(nominal, spec, sc.mass_factor)
            loop = ClosedLoop(nominal, sc, controller=job["controller"], estimator=job["estimator"], seed=spec.seed,
                              physics_hz=job["physics_hz"], control_hz=job["control_hz"], true_airframe=true_af)
            res = loop.run(job["duration_s"])
        m = dict(res.metrics)
    except Exception as exc:  # noqa: BLE001 - one bad run is reported, the batch goes on
        m = {"error": f"{type(exc).__name__}: {exc}", "crashed": False}
    m["spec"] = dataclasses.asdict(spec)
    return m


def flatten_metrics(m: dict) -> dict[str, float]:
    """Numeric metrics as ``name -> float`` (nested dicts as ``name.key``); None/bool/str skipped."""
    out: dict[str, float] = {}
    for k, v in m.items():
        if k in ("spec", "seed", "duration_s", "realtime_factor", "crashed"):
            continue
        if isinstance(v, dict):
            for kk, vv in v.items():
                if isinstance(vv, (int, float)) and not isinstance(vv, bool):
                    out[f"{k}.{kk}"] = float(vv)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = float(v)
    return out


def summarize(results: list[dict]) -> dict:
    """mean / p95 / worst (max: every metric is an error, a time or a count) / n per metric, the crash
    and error counts, and the index of the worst run per metric."""
    per: dict[str, list[tuple[float, int]]] = {}
    for r in results:
        idx = r.get("spec", {}).get("index", -1)
        for k, v in flatten_metrics(r).items():
            if math.isfinite(v):
                per.setdefault(k, []).append((v, idx))
    metrics = {}
    for k, vals in sorted(per.items()):
        a = np.array([v for v, _ in vals])
        worst = int(np.argmax(a))
        metrics[k] = {"mean": float(np.mean(a)), "p95": float(np.percentile(a, 95)), "worst": float(a[worst]),
                      "worst_run": vals[worst][1], "n": int(len(a))}
    return {"runs": len(results), "crashes": sum(1 for r in results if r.get("crashed")),
            "errors": sum(1 for r in results if "error" in r),
            "crashed_runs": [r["spec"]["index"] for r in results if r.get("crashed")], "metrics": metrics}


def run_batch(specs: list[RunSpec], *, airframe: str, scenario: str, controller: str = "lqr", estimator: str = "ekf",
              duration_s: float | None = None, physics_hz: float = 1000.0, control_hz: float = 250.0,
              jobs: int | None = None, on_done: Callable[[dict], None] | None = None) -> list[dict]:
    """Fly every spec on ``jobs`` worker processes (default: the CPU count); results in spec order.
    ``on_done(result)`` is called as each run finishes (progress)."""
    base = {"airframe": airframe, "scenario": scenario, "controller": controller, "estimator": estimator,
            "duration_s": duration_s, "physics_hz": physics_hz, "control_hz": control_hz}
    todo = [{**base, "spec": dataclasses.asdict(s)} for s in specs]
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    results: list[dict | None] = [None] * len(todo)
    if jobs == 1:
        for i, j in enumerate(todo):
            results[i] = run_one(j)
            if on_done:
                on_done(results[i])
        return results  # type: ignore[return-value]
    with cf.ProcessPoolExecutor(max_workers=min(jobs, len(todo)) or 1) as ex:
        futs = {ex.submit(run_one, j): i for i, j in enumerate(todo)}
        for fut in cf.as_completed(futs):
            i = futs[fut]
            try:
                results[i] = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker died (e.g. killed): count it
                results[i] = {"error": f"worker: {type(exc).__name__}: {exc}", "crashed": False,
                              "spec": todo[i]["spec"]}
            if on_done:
                on_done(results[i])  # type: ignore[arg-type]
    return results  # type: ignore[return-value]


def format_summary(s: dict) -> str:
    """The summary as a text table."""
    lines = [f"{'metric':42s} {'mean':>10s} {'p95':>10s} {'worst':>10s} {'run':>5s} {'n':>4s}"]
    for k, v in s["metrics"].items():
        lines.append(f"{k:42s} {v['mean']:10.4g} {v['p95']:10.4g} {v['worst']:10.4g} {v['worst_run']:5d} {v['n']:4d}")
    lines.append(f"runs {s['runs']}, crashes {s['crashes']}"
                 + (f" (runs {', '.join(map(str, s['crashed_runs']))})" if s["crashed_runs"] else "")
                 + (f", errors {s['errors']}" if s["errors"] else ""))
    return "\n".join(lines)
