"""The comparison's figures (matplotlib, Agg): the paper's Figs. 4-18 and overlays of every controller.

* ``fig04-disturbance.png``: the disturbances of the attitude experiment, as injected (Fig. 4).
* ``<rig>/<experiment>/<controller>.png``: reference input, shaped reference and output of the
  experiment's two axes (elevation and pitch: Figs. 5-6, 9-12, 15-16; travel and pitch: Figs. 7-8,
  13-14, 17-18), and both voltages.  A failed run says so in red in its title.
* ``<rig>/<experiment>/overlay-<axis>.png``: every controller on one axis; ``voltages.png``.
Traces are the runs' telemetry, decimated to 50 Hz for the overlays.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..plot import draw_axis, draw_voltages, pyplot as _plt

_DEG = 180.0 / math.pi


def _arr(trace: dict, key: str) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in trace.get(key, [])], float)


def _axes_of(result: dict) -> tuple[str, str]:
    return ("travel", "pitch") if "travel" in result["index_axes"] else ("elevation", "pitch")


def _title(result: dict) -> tuple[str, str]:
    j = result["job"]
    base = f"{j['controller']} on {j['rig']} ({result['summary'].get('rig_model')}), {j['experiment']}"
    if result["failed"]:
        return base + ": FAILED, " + "; ".join(result["failed"]), "red"
    return base, "black"


def run_figure(result: dict, path: Path) -> None:
    """One run: its two axes (input, shaped reference, output, in degrees) and its voltages."""
    plt = _plt()
    tr = result["trace"]
    t = _arr(tr, "t")
    a1, a2 = _axes_of(result)
    fig, axs = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    tel = {k: _arr(tr, k) for k in tr}
    for ax, name in zip(axs, (a1, a2)):
        draw_axis(ax, t, name, tel)
    draw_voltages(axs[2], t, tel["v_front"], tel["v_back"])
    axs[2].set_xlabel("t (s)")
    t0 = result["scenario"]["index_from_s"]
    for ax in axs:
        ax.axvline(t0, color="0.8", lw=0.8)
    title, color = _title(result)
    fig.suptitle(title, color=color, fontsize=10)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.94, bottom=0.07, hspace=0.12)   # fixed: tight_layout
    # draws the figure twice, a third of compare's plotting time
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def overlay_figures(results: list[dict], out_dir: Path) -> list[Path]:
    """Per (rig, experiment): one figure per axis with every controller, and one of the voltages."""
    plt = _plt()
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((r["job"]["rig"], r["job"]["experiment"]), []).append(r)
    written = []
    for (rig, exp), rs in groups.items():
        d = out_dir / rig / exp
        d.mkdir(parents=True, exist_ok=True)
        for name in dict.fromkeys(a for r in rs for a in _axes_of(r)):
            fig, ax = plt.subplots(figsize=(8, 4))
            first = rs[0]["trace"]
            ax.plot(_arr(first, "t"), _arr(first, f"input_{name}") * _DEG, "k--", lw=1, label="reference input")
            for i, r in enumerate(rs):
                lab = r["job"]["controller"] + (" (FAILED)" if r["failed"] else "")
                ax.plot(_arr(r["trace"], "t"), _arr(r["trace"], name) * _DEG, color=f"C{i}", lw=1.2, label=lab,
                        ls=":" if r["failed"] else "-")
            ax.set_title(f"{name}, every controller: {rig}, {exp}", fontsize=10)
            ax.set_xlabel("t (s)")
            ax.set_ylabel(f"{name} (deg)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, ncol=2)
            fig.subplots_adjust(left=0.09, right=0.98, top=0.91, bottom=0.13)
            p = d / f"overlay-{name}.png"
            fig.savefig(p, dpi=90)
            plt.close(fig)
            written.append(p)
        fig, axs = plt.subplots(len(rs), 1, figsize=(8, 1.6 * len(rs) + 0.8), sharex=True, squeeze=False)
        for ax, r in zip(axs[:, 0], rs):
            tt = _arr(r["trace"], "t")
            ax.plot(tt, _arr(r["trace"], "v_front"), "C3", lw=0.8, label="V_f")
            ax.plot(tt, _arr(r["trace"], "v_back"), "C2", lw=0.8, label="V_b")
            ax.set_ylabel(r["job"]["controller"], fontsize=8, color="red" if r["failed"] else "black")
            ax.grid(alpha=0.3)
        axs[0, 0].legend(fontsize=7, loc="upper right")
        axs[0, 0].set_title(f"motor voltages (V): {rig}, {exp}", fontsize=10)
        axs[-1, 0].set_xlabel("t (s)")
        fig.subplots_adjust(left=0.1, right=0.98, top=1 - 0.45 / fig.get_figheight(), bottom=0.5 / fig.get_figheight(),
                            hspace=0.15)
        p = d / "voltages.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    return written


def disturbance_figure(scenario: dict, path: Path, rate_hz: float = 500.0) -> Path:
    """Fig. 4: the disturbances the embedded rig injects (rad/s^2 on elevation and pitch)."""
    from firmware_sim.injection import Injection

    plt = _plt()
    inj = Injection.from_tables(scenario["disturbances"], scenario["faults"], scenario["source"])
    t = np.arange(0.0, scenario["duration_s"], 1.0 / rate_hz)
    d = np.array([inj.disturbance(float(x)) for x in t])
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, d[:, 0], "C0", label="on elevation")
    ax.plot(t, d[:, 1], "C1", label="on pitch")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("disturbance (rad/s^2)")
    ax.set_title(f"applied external disturbance ({scenario['name']}; the paper's Fig. 4)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.88, bottom=0.17)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
