"""One PNG of a closed-loop run: height, roll/pitch/yaw (truth, estimate, setpoint), motors, EKF NIS."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_run(series: dict[str, np.ndarray], path: str | Path, title: str = "") -> Path:
    """Draw the run to ``path`` (PNG, matplotlib Agg) and return the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = series["time_s"]
    x = series["truth_state"]
    e = series["est_euler_rad"]
    sp = series["setpoint"]
    fig, ax = plt.subplots(6, 1, figsize=(10, 14), sharex=True)
    ax[0].plot(t, -x[:, 2], label="truth")
    ax[0].plot(t, -series["est_pd_m"], label="estimate", alpha=0.8)
    ax[0].plot(t, -sp[:, 0], "--", label="setpoint")
    ax[0].set_ylabel("height [m]")
    for k, (name, idx) in enumerate((("roll", 6), ("pitch", 7), ("yaw", 8))):
        a = ax[1 + k]
        a.plot(t, np.degrees(x[:, idx]), label="truth")
        a.plot(t, np.degrees(e[:, k]), label="estimate", alpha=0.8)
        a.plot(t, np.degrees(sp[:, 1 + k]), "--", label="setpoint")
        a.set_ylabel(f"{name} [deg]")
    for i in range(series["cmd_us"].shape[1]):
        ax[4].plot(t, series["cmd_us"][:, i], label=f"motor {i + 1}")
    ax[4].set_ylabel("ESC command [µs]")
    ax[5].plot(t, series["nis_range"], ".", ms=2, label="range NIS")
    ax[5].plot(t, series["nis_accel"], ".", ms=2, label="accel NIS")
    ax[5].set_ylabel("EKF NIS")
    ax[5].set_yscale("symlog")
    ax[5].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
