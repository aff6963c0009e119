"""``open_sim_logger``: the McapLogger of a ``quadlink sim`` run, with the metadata replay needs.

Records in the ``quadlink`` metadata: airframe name, estimator/controller names and their full
configurations (the gains, as JSON), control and physics rates, seed, scenario and its arm time, the
command line and versions; attaches the airframe TOML (``airframe.toml``) and its motor model
(``motor_model.json``). Installs the SIGINT/SIGTERM handlers that finish the file. Optionally writes from a
separate process (``use_process_writer``: the default on 2+ cores).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

from quadlink.log.procwriter import ProcessLogger
from quadlink.log.writer import McapLogger, install_signal_finish


def _asdict(obj: Any) -> Any:
    return dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else obj


def sim_metadata(airframe: Any, args: Any) -> tuple[dict[str, Any], dict[str, bytes]]:
    """(metadata, attachments) for a sim run from its airframe and parsed CLI ``args``."""
    meta: dict[str, Any] = {
        "airframe": airframe.name,
        "estimator": getattr(args, "estimator", "ekf"),
        "controller": getattr(args, "controller", "lqr"),
        "seed": getattr(args, "seed", 0),
        "control_hz": getattr(args, "control_hz", 250.0),
        "physics_hz": getattr(args, "physics_hz", 1000.0),
        "scenario": getattr(args, "scenario", ""),
        "command_line": sys.argv,
        "schedule": "controller runs at every /control/setpoint log time on the latest estimate; "
                    "/estimate/state is logged at that time; idle /motors/command before arming",
    }
    try:
        from quadlink.control import load_config as load_ctrl

        meta["controller_config"] = _asdict(load_ctrl(getattr(args, "controller_config", None)))
    except Exception as exc:  # noqa: BLE001 - metadata must never stop a run
        meta["controller_config_error"] = str(exc)
    try:
        from quadlink.estimation import load_config as load_est

        meta["estimator_config"] = _asdict(load_est(meta["estimator"]))
    except Exception as exc:  # noqa: BLE001
        meta["estimator_config_error"] = str(exc)
    try:
        from quadlink.sim.scenarios import make_scenario

        meta["arm_time_s"] = make_scenario(meta["scenario"]).arm_time_s if meta["scenario"] else None
    except Exception:  # noqa: BLE001
        pass
    if meta.get("arm_time_s") is None:
        meta.pop("arm_time_s", None)
    atts: dict[str, bytes] = {}
    src = Path(str(getattr(airframe, "source", "")))
    if src.suffix == ".toml" and src.is_file():
        atts["airframe.toml"] = src.read_bytes()
    try:
        atts["motor_model.json"] = json.dumps(
            {k: v for k, v in dataclasses.asdict(airframe.motor).items() if not k.startswith("_")}, default=str
        ).encode()
    except Exception:  # noqa: BLE001
        pass
    return meta, atts


def use_process_writer() -> bool:
    """Default of ``open_sim_logger(process=None)``: the writer process on a machine with 2+ cores
    (``QUADLINK_LOG_PROCESS=0`` writes in process, ``=1`` always in a process).

    The closed loop then only takes its windows (``quadlink.sim.tick_log``) and pickles them to the writer,
    which ranks, encodes, compresses and writes them on the other core. On the 2-vCPU VM it was measured on
    (``scripts/bench_log.py --cli-runs``), ``quadlink sim`` ran 7-9 % slower with the log (medians; single
    runs 6-13 %, depending on the host's load), against 14-23 % writing in process. About half of that is
    the loop's own taking; the other half is the writer running beside it (any work on the second vCPU slows
    this one). It helps only when a core is free."""
    v = os.environ.get("QUADLINK_LOG_PROCESS", "").strip()
    if v in ("0", "1"):
        return v == "1"
    return (os.cpu_count() or 1) >= 2


def open_sim_logger(path: str | Path, *, airframe: Any, args: Any, signals: bool = True, process: bool | None = None,
                    **kw: Any) -> McapLogger | ProcessLogger:
    """The logger ``quadlink sim --log`` writes to (signal handlers installed when ``signals``).

    ``process`` (default ``use_process_writer()``): encode and write in a writer process
    (``quadlink.log.procwriter``; the same file).
    """
    meta, atts = sim_metadata(airframe, args)
    # no fsync for a simulation's log: a SIGKILL leaves the page cache (what the periodic flush wrote) intact,
    # fsync guards only against an OS crash or power loss, and costs ~10 ms per flush here; hil, vehicle and
    # offboard logs (quadlink.log.runlog) keep it
    kw.setdefault("fsync", False)
    # 2 MB chunks (the logger's default is 0.5 MB): fewer chunk records, message indexes and compressor calls —
    # the writer process's CPU per 60 s sim log 124 -> 110 ms. A chunk is still closed after
    # ``flush_interval_s`` of wall time, so a SIGKILL loses no more than before
    kw.setdefault("chunk_size", 2 << 20)
    if process is None:
        process = use_process_writer()
    lg: McapLogger | ProcessLogger
    if process:
        lg = ProcessLogger(path, metadata=meta, attachments=atts, **kw)
    else:
        lg = McapLogger(path, metadata=meta, attachments=atts, **kw)
    if signals:
        try:
            install_signal_finish(lg)
        except ValueError:  # not the main thread
            pass
    return lg
