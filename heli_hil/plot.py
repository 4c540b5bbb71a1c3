"""``heli-hil plot <log-dir>``: a finished run drawn from what it wrote.

References and outputs per axis (the scenario's reference input, the shaped reference the
controller followed, the measured angle), both motor voltages, the loop's lateness (timing.csv),
and every fault of summary.json marked where it happened.  PNG by default (matplotlib, Agg: no
display needed); ``--out FILE.html`` writes one self-contained page (the figure embedded, the
summary's figures beside it) that any browser opens offline.  The drawing helpers are shared
with ``compare``'s figures.
"""
from __future__ import annotations

import base64
import html
import io
import json
import math
from pathlib import Path

import numpy as np

from heli_plant.recorded import read_columns

from .schema import ConfigError

_DEG = 180.0 / math.pi
AXES = ("elevation", "pitch", "travel")


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


#: the columns a plot draws from telemetry.csv and timing.csv
TELEMETRY_COLUMNS = ("t", *AXES, *(f"ref_{a}" for a in AXES), "v_front", "v_back")
TIMING_COLUMNS = ("lateness_us",)


def read_log(path: Path, required, notes: list[str]) -> dict[str, np.ndarray]:
    """A CSV log of the run as named float columns (heli_plant.recorded: a bad file is one ConfigError
    line naming it and the row or column); a last row cut short is left out, said in ``notes``."""
    cols = read_columns(path, required, cut_last=True, error=ConfigError)
    if cols.note:
        notes.append(cols.note)
    return cols.data


def read_summary(path: Path, notes: list[str]) -> dict:
    """summary.json as a dict; a file that is not one (cut short, not JSON) is said in ``notes`` and the run
    drawn without it, as without the file."""
    if not path.is_file():
        return {}
    try:
        summary = json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:
        notes.append(f"{path}: not read ({getattr(exc, 'strerror', None) or str(exc).splitlines()[0]}): "
                     "drawn without it")
        return {}
    if not isinstance(summary, dict):
        notes.append(f"{path}: not a run's summary (a JSON {type(summary).__name__}): drawn without it")
        return {}
    return summary


def draw_axis(ax, t, name: str, tel: dict, color: str = "C0") -> None:
    """One angle: reference input (dashed), shaped reference (grey), output, in degrees."""
    if f"input_{name}" in tel:
        ax.plot(t, tel[f"input_{name}"] * _DEG, "k--", lw=1, label="reference input")
    ax.plot(t, tel[f"ref_{name}"] * _DEG, color="0.6", lw=1, label="shaped reference")
    ax.plot(t, tel[name] * _DEG, color, lw=1.3, label="output")
    ax.set_ylabel(f"{name} (deg)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7)


def draw_voltages(ax, t, vf, vb) -> None:
    ax.plot(t, vf, "C3", lw=0.9, label="V_f")
    ax.plot(t, vb, "C2", lw=0.9, label="V_b")
    ax.set_ylabel("motor voltage (V)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7)


def mark_faults(axs, faults: list[dict]) -> None:
    for f in faults:
        if f.get("t") is None or f.get("phase") not in (None, "flight"):
            continue
        for ax in axs:
            ax.axvline(f["t"], color="red", lw=1.2)
        axs[0].annotate(f["kind"], (f["t"], 1.0), xycoords=("data", "axes fraction"), color="red",
                        fontsize=8, ha="right", va="top", rotation=90)


def mark_events(axs, events: list[dict]) -> None:
    """The control channel's applied changes (events.csv): a dashed line and the request, on every axis."""
    for e in events:
        if e["outcome"] != "applied":
            continue
        for ax in axs:
            ax.axvline(e["t"], color="0.4", lw=0.8, ls="--")
        axs[0].annotate(e["request"][:40], (e["t"], 0.0), xycoords=("data", "axes fraction"), color="0.3",
                        fontsize=7, ha="right", va="bottom", rotation=90)


def run_figure(log_dir: Path, notes: list[str] | None = None):
    """The figure of one run (a matplotlib Figure) and its summary; what was left out goes to ``notes``."""
    log_dir = Path(log_dir)
    notes = [] if notes is None else notes
    tpath = log_dir / "telemetry.csv"
    if not tpath.is_file():
        raise ConfigError(f"{log_dir}: no telemetry.csv (not a run's log directory?)")
    tel = read_log(tpath, TELEMETRY_COLUMNS, notes)
    if len(tel["t"]) == 0:
        raise ConfigError(f"{tpath}: no rows (the run never flew)")
    summary = read_summary(log_dir / "summary.json", notes)
    timing = read_log(log_dir / "timing.csv", TIMING_COLUMNS, notes) if (log_dir / "timing.csv").is_file() else None
    plt = pyplot()
    n = 5 if timing is not None else 4
    fig, axs = plt.subplots(n, 1, figsize=(9, 2.1 * n + 0.6), sharex=True)
    t = tel["t"]
    for ax, name in zip(axs, AXES):
        draw_axis(ax, t, name, tel)
    draw_voltages(axs[3], t, tel["v_front"], tel["v_back"])
    if timing is not None:
        m = min(len(t), len(timing["lateness_us"]))
        axs[4].plot(t[:m], timing["lateness_us"][:m], "C4", lw=0.7)
        axs[4].set_ylabel("lateness (us)")
        axs[4].grid(alpha=0.3)
    axs[-1].set_xlabel("t (s, flight time)")
    faults = summary.get("faults") or []
    mark_faults(list(axs), faults)
    from .mcap_log import read_events
    try:
        events = read_events(log_dir)
    except (OSError, UnicodeDecodeError) as exc:
        notes.append(f"{log_dir / 'events.csv'}: not read ({getattr(exc, 'strerror', None) or exc}): "
                     "drawn without it")
        events = []
    mark_events(list(axs), events)
    title = (f"{summary.get('controller', '?')} on {summary.get('bus', '?')} ({summary.get('rig', '?')}), "
             f"scenario {summary.get('scenario', '?')}: {summary.get('exit_reason', 'no summary')}")
    fig.suptitle(title, fontsize=10, color="red" if faults else "black")
    fig.tight_layout()
    return fig, summary


def plot(log_dir: str | Path, out: str | Path | None = None, notes: list[str] | None = None) -> Path:
    """Draw ``log_dir`` to ``out`` (default: ``<log_dir>/plot.png``); ``.png`` or ``.html``.  What the
    drawing left out (a cut last row, an unreadable summary) goes to ``notes``."""
    log_dir = Path(log_dir)
    if not (log_dir / "telemetry.csv").is_file():
        raise ConfigError(f"{log_dir}: no telemetry.csv here (not a run's log directory?)")
    given = str(out) if out is not None else None
    out = Path(out) if out is not None else log_dir / "plot.png"
    if out.is_dir() or (given or "").endswith("/"):   # (Path drops a trailing slash: 'a.html/' was a file)
        raise ConfigError(f"--out: {given!r} is a directory: name the file (FILE.png or FILE.html)")
    kind = out.suffix.lower()   # a.PNG is a PNG
    if kind not in (".png", ".html"):
        raise ConfigError(f"--out: {str(out)!r}: the plot is written as .png or .html")
    if not out.parent.is_dir():
        raise ConfigError(f"--out: {str(out.parent)!r} is not a directory")
    fig, summary = run_figure(log_dir, notes)
    plt = pyplot()
    try:
        if kind == ".png":
            fig.savefig(out, dpi=90, format="png")
        else:
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=90)
            img = base64.b64encode(buf.getvalue()).decode("ascii")
            rows = "".join(f"<tr><th>{html.escape(ax)}</th>" + "".join(
                f"<td>{'-' if m.get(k) is None else f'{m[k]:.4g}'}</td>" for k in ("ise", "iae", "itae", "rmse"))
                + "</tr>" for ax, m in (summary.get("tracking") or {}).items())
            out.write_text(f"<!doctype html><meta charset='utf-8'><title>{html.escape(str(log_dir))}</title>"
                           f"<h1>{html.escape(str(log_dir))}</h1><img alt='the run' src='data:image/png;base64,{img}'>"
                           f"<table><tr><th>axis</th><th>ISE</th><th>IAE</th><th>ITAE</th><th>RMSE</th></tr>{rows}"
                           f"</table><pre>{html.escape(json.dumps(summary.get('faults', []), indent=1))}</pre>\n")
    except OSError as exc:
        raise ConfigError(f"--out: {str(out)!r} cannot be written: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    return out
