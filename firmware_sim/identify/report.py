"""What identification writes: the rig file with its comment block, report.json, the plots and the
summary on stdout."""
from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path
from typing import Sequence

import numpy as np

from heli_plant.compiled import lanes_summary
from heli_plant.params import BrentariParams, RigParams

from .procedure import Outcome
from .runs import AXES, QUANT_RMS
from .uncertainty import REL_LIMIT, unidentifiable_text


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        s = f"{v:.7g}"
        if "e" not in s and "." not in s and "inf" not in s and "nan" not in s:
            s += ".0"
        return s
    if isinstance(v, str):
        return json.dumps(v)
    raise TypeError(v)


def rig_toml(p: RigParams, header: Sequence[str] = (), firmware: dict | None = None) -> str:
    """A rig file (``[rig]``, ``[rig.brentari]`` for that model, ``[firmware]``) that ``load_rig_file`` reads back."""
    lines = [("# " + h).rstrip() for h in header]
    lines.append("[rig]")
    for f in fields(RigParams):
        if f.name == "brentari":
            continue
        lines.append(f"{f.name} = {_fmt(getattr(p, f.name))}")
    if p.model == "brentari":
        lines.append("")
        lines.append("[rig.brentari]")
        for f in fields(BrentariParams):
            lines.append(f"{f.name} = {_fmt(float(getattr(p.brentari, f.name)))}")
    if firmware:
        lines.append("")
        lines.append("[firmware]")
        for k, v in firmware.items():
            lines.append(f"{k} = {_fmt(v)}")
    return "\n".join(lines) + "\n"


def _deg(x: float) -> str:
    return f"{math.degrees(x):.4g}"


def header_lines(o: Outcome, start_path: str | None, when: str) -> list[str]:
    h = [f"Identified by `heli-rig identify` on {when}: model {o.spec.name}, started from "
         f"{start_path or 'the default rig (Quanser setup file)'}.",
         "inputs:"]
    for r in o.inputs:
        h.append(f"  {r.path} ({r.duration:.2f} s, {len(r.t)} rows, sha256 {r.sha256[:16]})")
    h.append(f"method: least squares on the replayed angles, {o.segments} segments of {o.segment_s:g} s "
             "re-initialised from the measured state")
    h.append(f"fitted: {', '.join(o.free)}")
    for n, why in o.held.items():
        if why == "not in --free" or n not in o.start_values:
            continue
        h.append(f"held at the start value: {n} = {o.values[n]:.6g} ({why})")
    if o.unidentifiable:
        h.append("NOT IDENTIFIABLE from these runs (held at the start file's values): "
                 + "; ".join(unidentifiable_text(n, u) for n, u in o.unidentifiable.items()))
    for w in o.warnings:
        h.append(f"WARNING: {w}")
    h.append("estimate +- 1 sigma (start value):")
    for n in o.free:
        p = o.spec.param(n)
        h.append(f"  {n:<22} {o.values[n]:>12.6g} +- {o.sigma[n]:<10.3g} {p.unit:<7} ({o.start_values[n]:.6g})")
    h.append("segment replay RMSE (deg) per axis, start -> identified:")
    for f in o.fit_rmse:
        if "error" in f:
            continue
        h.append(f"  fit      {f['path']}: " + ", ".join(
            f"{ax} {_deg(f['before'][ax])} -> {_deg(f['after'][ax])}" for ax in AXES))
    for f in o.validate_rmse:
        if "error" in f:
            h.append(f"  validate {f['path']}: {f['error']}")
            continue
        h.append(f"  validate {f['path']}: " + ", ".join(
            f"{ax} {_deg(f['before'][ax])} -> {_deg(f['after'][ax])}" for ax in AXES))
    h.append("")
    return h


def report_dict(o: Outcome, start_path: str | None, out_path: str) -> dict:
    return {
        "model": o.spec.name, "start": start_path, "out": out_path,
        "inputs": [{"path": r.path, "rows": len(r.t), "duration_s": r.duration, "sha256": r.sha256}
                   for r in o.inputs],
        "validate": [{"path": r.path, "rows": len(r.t), "duration_s": r.duration, "sha256": r.sha256}
                     for r in o.validate],
        "segments": o.segments, "segment_s": o.segment_s, "seconds": round(o.seconds, 3), "passes": o.passes,
        "batch_lanes": lanes_summary(),
        "parameters": {n: {"start": o.start_values[n], "estimate": o.values[n], "sigma": o.sigma.get(n),
                           "unit": o.spec.param(n).unit, "fitted": n in o.free,
                           "held": o.held.get(n), "relative_sigma_at_resolution": o.sensitivity.get(n),
                           "doc": o.spec.param(n).doc}
                       for n in o.spec.names()},
        "unidentifiable": o.unidentifiable, "warnings": o.warnings,
        "identifiability": {"relative_sigma_limit": REL_LIMIT, "quantisation_rms_rad": QUANT_RMS},
        "residual_autocorrelation_rows": o.autocorr_rows,
        "rmse_rad": {"fit": o.fit_rmse, "validate": o.validate_rmse, "open_loop": o.open_loop},
    }


def plot_report(o: Outcome, out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for kind, runs, preds in (("fit", o.inputs, o.batches["fit"]), ("validate", o.validate, o.batches["validate"])):
        for i, (run, bp) in enumerate(zip(runs, preds)):
            if bp is None:
                continue
            b, pred = bp
            fig, axs = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
            for a, ax in enumerate(AXES):
                axx = axs[a]
                axx.plot(run.t, np.degrees(run.meas[:, a]), color="black", lw=0.8, label="measured")
                for k, (lab, col, ls) in enumerate((("start", "tab:orange", "--"), ("identified", "tab:blue", "-"))):
                    tt = np.vstack((b.tmeas, np.full((1, b.nseg), np.nan))).T.ravel()
                    yy = np.vstack((np.degrees(pred[a, :, :, k]), np.full((1, b.nseg), np.nan))).T.ravel()
                    axx.plot(tt, yy, color=col, ls=ls, lw=1.0, label=f"{lab} ({o.segment_s:g} s segments)")
                axx.set_ylabel(f"{ax} (deg)")
                axx.grid(alpha=0.3)
            axs[0].legend(loc="upper right", fontsize=8)
            axs[3].plot(run.t, run.vf, lw=0.6, color="tab:red", label="v_front")
            axs[3].plot(run.t, run.vb, lw=0.6, color="tab:green", label="v_back")
            axs[3].set_ylabel("voltage (V)")
            axs[3].set_xlabel("t (s)")
            axs[3].legend(loc="upper right", fontsize=8)
            axs[3].grid(alpha=0.3)
            fig.suptitle(f"{kind}: {run.path} — model {o.spec.name}, predicted vs measured", fontsize=10)
            fig.tight_layout()
            p = out_dir / f"{kind}-{i + 1}.png"
            fig.savefig(p, dpi=90)
            plt.close(fig)
            files.append(p)
    return files


def print_summary(o: Outcome, out) -> None:
    dur = sum(r.duration for r in o.inputs)
    print(f"heli-rig identify: model {o.spec.name}, {len(o.inputs)} run(s), {dur:.1f} s; {o.segments} segments "
          f"of {o.segment_s:g} s; {o.seconds:.1f} s", file=out)
    print(f"  {'parameter':<22} {'start':>11} {'identified':>11} {'+- 1 sigma':>11}  {'unit':<7} change", file=out)
    for n in o.spec.names():
        if n not in o.free and n not in o.unidentifiable:
            continue
        s, v = o.start_values[n], o.values[n]
        ch = f"{100 * (v - s) / s:+.1f} %" if s != 0 else ""
        sg = f"{o.sigma[n]:.3g}" if n in o.sigma else "held"
        print(f"  {n:<22} {s:>11.5g} {v:>11.5g} {sg:>11}  {o.spec.param(n).unit:<7} {ch}", file=out)
    for n, why in o.held.items():
        if n in o.spec.anchors and n not in o.unidentifiable:
            print(f"  held: {n} = {o.values[n]:.5g} ({why})", file=out)
    print("  segment replay RMSE (deg), start -> identified:", file=out)
    for kind, rows in (("fit", o.fit_rmse), ("validate", o.validate_rmse)):
        for f in rows:
            if "error" in f:
                print(f"    {kind:<8} {f['path']}: {f['error']}", file=out)
                continue
            print(f"    {kind:<8} {f['path']}: " + ", ".join(
                f"{ax} {_deg(f['before'][ax])} -> {_deg(f['after'][ax])}" for ax in AXES), file=out)
    for f in o.open_loop:
        parts = []
        for k in ("before", "after"):
            v = f[k]
            parts.append(v if isinstance(v, str) else "/".join(_deg(v[ax]) for ax in AXES))
        print(f"    open loop from the log's start (elevation/pitch/travel, deg; diverges on any unstable flight): "
              f"{f['path']}: {parts[0]} -> {parts[1]}", file=out)

