"""PNG plots of cycle-model results (matplotlib, Agg backend; nothing is shown on screen).

``plot_cycle`` writes the crank-angle figures of thesis Figs 2.5 and 3.2–3.5 (chamber pressure,
ICV lift and flow, OCV flow, leakage of plunger 1) and of paper Fig. 5 (rail pressure and the
pump, injector and HPV flows over the cycle).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _title(res) -> str:
    return res.points[0] if res.points else ""


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_cycle(res, out_dir: str | Path) -> list[Path]:
    """Write the standard crank-angle figures of one point; returns the PNG paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    th = res.crank_angle_deg
    tr = res.traces
    sel = th >= res.warmup_revolutions * 360.0  # periodic part: skip the warm-up
    th_rel = th[sel] - th[sel][0]
    paths = []

    def single(name, key, ylabel, title, fname, every=True):
        fig, ax = plt.subplots(figsize=(8, 4))
        y = np.asarray(tr[key])[sel]
        if y.ndim == 2:
            for j in range(y.shape[1] if every else 1):
                ax.plot(th_rel, y[:, j], lw=1.0, label=f"plunger {j + 1}")
            ax.legend(loc="best", fontsize=8)
        else:
            ax.plot(th_rel, y, lw=1.0)
        ax.set_xlabel("crank angle relative to start of the periodic window (deg)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}\n{_title(res)}", fontsize=9)
        ax.grid(alpha=0.3)
        paths.append(_save(fig, out / fname))

    single("p", "p_chamber", "pumping chamber pressure (bar)", "Chamber pressure (thesis Fig. 3.2)",
           "chamber_pressure.png", every=False)
    # ICV lift and flow (thesis Figs 2.5, 3.3)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a1.plot(th_rel, np.asarray(tr["x_icv"])[sel][:, 0], lw=1.0)
    a1.set_ylabel("ICV lift (mm)")
    a1.set_title(f"ICV of plunger 1 (thesis Figs 2.5, 3.3)\n{_title(res)}", fontsize=9)
    a2.plot(th_rel, np.asarray(tr["m_icv"])[sel][:, 0], lw=1.0)
    a2.set_ylabel("ICV flow (g/s)")
    a2.set_xlabel("crank angle (deg)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    paths.append(_save(fig, out / "icv.png"))
    single("o", "m_ocv", "OCV flow (g/s)", "OCV flow (thesis Fig. 3.4)", "ocv_flow.png", every=False)
    single("l", "m_leak", "plunger leakage (g/s)", "Plunger leakage (thesis Fig. 3.5)", "leakage.png", every=False)

    # paper Fig. 5: rail pressure and the three flows
    fig, axs = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    axs[0].plot(th_rel, np.asarray(tr["p_rail"])[sel], lw=1.0)
    axs[0].set_ylabel("rail pressure (bar)")
    axs[0].set_title(f"Rail pressure and flows (paper Fig. 5)\n{_title(res)}", fontsize=9)
    axs[1].plot(th_rel, np.asarray(tr["m_orifice"])[sel], lw=1.0)
    axs[1].set_ylabel("pump flow into rail (g/s)")
    axs[2].plot(th_rel, np.asarray(tr["m_injected"])[sel] + np.asarray(tr["m_pilot"])[sel], lw=1.0)
    axs[2].set_ylabel("injector flow (g/s)")
    axs[3].plot(th_rel, np.asarray(tr["m_hpv"])[sel], lw=1.0)
    axs[3].set_ylabel("HPV flow (g/s)")
    axs[3].set_xlabel("crank angle (deg)")
    for a in axs:
        a.grid(alpha=0.3)
    paths.append(_save(fig, out / "rail_and_flows.png"))
    return paths


def plot_batch_summary(rows: list[dict], out_dir: str | Path, key: str = "mean_hpp_delivered_g_s") -> Path:
    """Bar chart of one summary quantity over the points of a batch."""
    out = Path(out_dir)
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * len(rows)), 4))
    ax.bar(np.arange(len(rows)), [r[key] for r in rows])
    ax.set_xlabel("point")
    ax.set_ylabel(key)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, out / f"batch_{key}.png")
