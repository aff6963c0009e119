"""The ``identify --plot`` figure (matplotlib Agg, PNG): measured vs simulated thrust over time with the fit
and validation parts marked, the static curve with plateau points and its 95 % band, a zoom on one step
up and one step down, and the residual histogram."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from calibration.fit import Identification
from calibration.validate import Validation


def plot_identification(ident: Identification, val: Validation, path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = ident.record
    t, y = rec.time_s, ident.measured_n
    ok = np.isfinite(y)
    fig, ax = plt.subplots(2, 3, figsize=(15, 8))
    a = ax[0, 0]
    a.plot(t[ok], y[ok], ".", ms=1.5, color="0.5", label="measured")
    if val.simulated_n is not None:
        s = val.simulated_n
        a.plot(t[ok], s[ok], "-", lw=0.8, color="C0", label="model")
    if np.isfinite(ident.t_split_s) and ident.dynamic:
        a.axvspan(ident.t_split_s, t[-1], color="C1", alpha=0.12, label="validation (not fitted)")
    a.set_xlabel("time [s]")
    a.set_ylabel("thrust [N]")
    a.set_title("measured vs simulated")
    a.legend(fontsize=7)

    a = ax[0, 1]
    u = np.linspace(ident.pwm_min_us, ident.pwm_max_us, 400)
    f = ident.static_thrust_n(u)
    band = ident.static_band_n(u)
    on = u >= ident.spin_threshold_us
    a.fill_between(u[on], (f - band)[on], (f + band)[on], color="C0", alpha=0.25, label="95 % band")
    a.plot(u, f, "-", color="C0", label="static curve")
    for part, col in (("fit", "k"), ("validation", "C1")):
        pts = [p for p in ident.plateaus if p.part == part]
        if pts:
            a.plot([p.cmd_us for p in pts], [p.mean_n - ident.thrust_offset_n for p in pts], "o", ms=3, color=col,
                   label=f"plateaus ({part})")
    a.axvline(ident.spin_threshold_us, color="0.6", ls=":", lw=1)
    a.set_xlabel("command [µs]")
    a.set_ylabel("steady thrust [N]")
    a.set_title("static curve")
    a.legend(fontsize=7)

    ups = [s for s in ident.steps if s.up]
    dns = [s for s in ident.steps if not s.up]
    for a, group, title in ((ax[1, 0], ups, "step up"), (ax[1, 1], dns, "step down")):
        if not group:
            a.text(0.5, 0.5, f"no {title}", ha="center", transform=a.transAxes)
            a.set_title(title)
            continue
        st = max(group, key=lambda s: abs(s.delta_n))
        w = max(10 * max(ident.time_constant_s or 0.02, ident.time_constant_down_s or 0.02) +
                (ident.dead_time_s or 0), 0.1)
        m = ok & (t >= st.t_s - 0.2 * w) & (t <= st.t_s + w)
        a.plot((t[m] - st.t_s) * 1e3, y[m], "o", ms=3, color="0.4", label="measured")
        if val.simulated_n is not None:
            a.plot((t[m] - st.t_s) * 1e3, val.simulated_n[m], "-", color="C0", label="model")
        a.axvline(0, color="0.6", ls=":")
        a.set_xlabel("time from command step [ms]")
        a.set_ylabel("thrust [N]")
        a.set_title(f"{title}: {st.from_us:.0f} -> {st.to_us:.0f} µs")
        a.legend(fontsize=7)

    a = ax[1, 2]
    if val.residual_n is not None:
        r = val.residual_n[np.isfinite(val.residual_n)]
        a.hist(r, bins=80, color="C2")
        a.set_title(f"residuals (std {np.std(r):.3g} N)")
        a.set_xlabel("measured - model [N]")
    ax[0, 2].axis("off")
    lines = [f"τ_up   {1e3 * ident.time_constant_s:.2f} ms" if ident.time_constant_s else "τ not identifiable",
             f"τ_down {1e3 * ident.time_constant_down_s:.2f} ms" if ident.time_constant_down_s else "",
             f"dead time {1e3 * ident.dead_time_s:.1f} ms" if ident.dead_time_s is not None else "",
             f"dead time down {1e3 * ident.dead_time_down_s:.1f} ms" if ident.dead_time_down_s is not None else "",
             f"tare {ident.thrust_offset_n:.3f} N", f"γ {ident.gamma:.4g} N·m/N" if ident.gamma else "",
             f"NRMSE fit {val.nrmse:.4f}" if val.nrmse is not None else "",
             f"NRMSE validation {val.validation_nrmse:.4f}" if val.validation_nrmse is not None else ""]
    warn = "\n".join(textwrap.fill("! " + w, 62) for w in ident.warnings[:5])
    ax[0, 2].text(0.0, 1.0, "\n".join(x for x in lines if x) + "\n\n" + warn,
                  va="top", fontsize=8, family="monospace", wrap=True, transform=ax[0, 2].transAxes)
    fig.suptitle(Path(rec.source).name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
