"""What a sweep writes: ``sweep.json``, ``sweep.csv``, ``sweep.md``, box plots, and a tuning's best config.

A run *passed* when it stayed inside the safety limits (exit 0, no fault) and reached its
references (compare's held check on every judged axis: none found off at the end).  Spreads
(median, 5 % and 95 %) are taken over the draws that passed only: a run that failed is counted
and named, never averaged into a spread, so a controller that fails on every draw has no spread
at all and says so.  ``sweep.json`` is the same, byte for byte, for the same sweep file, seed and
code, whatever the workers; only its ``execution`` section (where and how long) differs.
"""
from __future__ import annotations

import csv
import json
import math
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .draws import deviations
from .plan import Plan, shown_path
from .spec import INDICES
from .tomlw import dumps


def index_value(tracking: dict, index: str, axes: list[str]) -> float | None:
    """The sweep's index of one run (lower is better); None when the run has no such figure."""
    parts = index.split(".")
    shaped = "shaped" in parts
    name = parts[-1]
    sel = [parts[0]] if parts[0] not in ("shaped",) and len(parts) > 1 else axes
    total = 0.0
    for ax in sel:
        t = (tracking or {}).get(ax) or {}
        v = (t.get("shaped") or {}).get(name) if shaped else t.get(name)
        if v is None or not math.isfinite(v):
            return None
        total += v
    return total


def _stats(vals: list[float]) -> dict | None:
    if not vals:
        return None
    a = np.asarray(vals, dtype=float)
    return {"n": len(vals), "median": float(np.median(a)), "p5": float(np.percentile(a, 5)),
            "p95": float(np.percentile(a, 95)), "min": float(a.min()), "max": float(a.max())}


def _score(vals: list[float], by: str) -> float:
    a = np.asarray(vals, dtype=float)
    return float({"worst": a.max, "median": lambda: np.median(a), "mean": a.mean,
                  "p95": lambda: np.percentile(a, 95)}[by]())


def _group(plan: Plan, runs: list[dict]) -> dict:
    """One controller's (or tuning point's) runs: shares, spreads, the worst draw, the failures."""
    spec = plan.spec
    axes = plan.index_axes
    done = [r for r in runs if r.get("status") is not None]
    draws = [r for r in done if r["draw"] is not None]
    nominal = next((r for r in done if r["draw"] is None), None)
    passed_draws = [r for r in draws if r["status"] == "passed"]
    spread = {}
    for ax in axes:
        spread[ax] = {k: _stats([r["tracking"][ax][k] for r in passed_draws
                                 if (r["tracking"].get(ax) or {}).get(k) is not None]) for k in INDICES}
    ranked = sorted(((index_value(r["tracking"], spec.index, axes), r) for r in passed_draws),
                    key=lambda vr: (-(vr[0] if vr[0] is not None else math.inf), vr[1]["id"]))
    failed_draws = [r for r in draws if r["status"] != "passed"]
    worst = None
    if failed_draws:
        r = failed_draws[0]
        worst = {"run": r["id"], "rig": r["rig"], "failed": True, "why": "; ".join(r["failed"])}
    elif ranked:
        v, r = ranked[0]
        worst = {"run": r["id"], "rig": r["rig"], "failed": False, "index": spec.index, "value": v}
    if worst is not None and worst["rig"] != "nominal":
        d = next(d for d in plan.draws if d.name == worst["rig"])
        worst["deviations"] = deviations(d.values, spec.params)
    reasons = Counter()
    for r in done:
        for why in r["failed"]:
            reasons[why.split(" at ")[0].split(" (")[0]] += 1
    return {"runs": len(runs), "done": len(done), "draws": len(draws),
            "inside_limits": sum(1 for r in done if r["inside_limits"]),
            "reached": sum(1 for r in done if r["reached"] is True),
            "judged": sum(1 for r in done if r["reached"] is not None),
            "passed": sum(1 for r in done if r["status"] == "passed"),
            "draws_passed": len(passed_draws),
            "failed_on_every_draw": bool(draws) and not passed_draws,
            "nominal": None if nominal is None else {
                "status": nominal["status"], "failed": nominal["failed"],
                "index": index_value(nominal["tracking"], spec.index, axes)},
            "failures": {"by_reason": dict(sorted(reasons.items())),
                         "runs": [{"run": r["id"], "why": "; ".join(r["failed"])} for r in done if r["failed"]]},
            "spread": spread if passed_draws else None,
            "index_spread": _stats([v for v, _ in ranked if v is not None]),
            "worst": worst}


def build(plan: Plan, outs: dict[str, dict], info: dict) -> dict:
    spec = plan.spec
    runs = []
    for run in plan.runs:
        rec = {"id": run.id, "controller": run.controller, "point": run.point, "rig": run.rig, "draw": run.draw,
               "reproduce": run.reproduce, "status": None}
        out = outs.get(run.id)
        if out is not None:
            res = dict(out["result"])
            res.pop("id", None)
            rec.update(res)
        runs.append(rec)
    groups = {}
    if spec.tuning is None:
        for label, _ in spec.controllers:
            groups[label] = _group(plan, [r for r in runs if r["controller"] == label])
    else:
        for pt in plan.points:
            groups[pt.name] = _group(plan, [r for r in runs if r["point"] == pt.name])
    best = None
    if spec.tuning is not None:
        scored = []
        for pt in plan.points:
            pr = [r for r in runs if r["point"] == pt.name]
            ok = all(r["status"] == "passed" for r in pr)
            vals = [index_value(r["tracking"], spec.index, plan.index_axes) for r in pr] if ok else []
            score = _score(vals, spec.tuning.by) if ok and vals and None not in vals else None
            groups[pt.name]["params"] = pt.values
            groups[pt.name]["score"] = score
            if score is not None:
                scored.append((score, pt.name))
        scored.sort()
        if scored:
            score, name = scored[0]
            pt = next(p for p in plan.points if p.name == name)
            best = {"point": name, "params": pt.values, "score": score, "index": spec.index, "by": spec.tuning.by,
                    "config_file": "best.toml", "ranking": [n for _, n in scored]}
    refused = Counter()
    for d in plan.draws:
        refused.update(d.refused)
    missing = [r["id"] for r in runs if r["status"] is None]
    execution = dict(info)
    execution["runs"] = {rid: o["execution"] for rid, o in sorted(outs.items())}
    return {"sweep": spec.to_dict() | {"text": spec.text},
            "seed": spec.seed, "kind": spec.kind,
            "nominal_rig": {"path": str(plan.nominal_path), "model": plan.model, "params": asdict(plan.nominal)},
            "experiment": {"label": spec.experiment[0], "path": str(spec.experiment[1])},
            "duration_s": plan.duration_s, "index": spec.index, "index_axes": plan.index_axes,
            "draws": [d.to_dict(f"rigs/{d.name}.toml") for d in plan.draws],
            "refused_draws": {"total": sum(refused.values()), "by_reason": dict(sorted(refused.items()))},
            "points": [p.to_dict() for p in plan.points],
            "runs": runs, "groups": groups, "best": best,
            "complete": not missing, "interrupted": bool(info.get("interrupted")), "missing": missing,
            "execution": execution}


# -- files ----------------------------------------------------------------------------------------

def write_csv(doc: dict, plan: Plan, path: Path) -> None:
    pnames = [p.name for p in plan.spec.params]
    cnames = [p.name for p in plan.spec.tuning.params] if plan.spec.tuning else []
    axes = plan.index_axes
    draw_vals = {d.index: d.values for d in plan.draws}
    point_vals = {p.name: p.values for p in plan.points}
    cols = (["id", "controller", "point", "rig", "draw", "status", "inside_limits", "reached", "exit_reason",
             "fault", "fault_t", "failed", "index"]
            + [f"p:{n}" for n in pnames] + [f"c:{n}" for n in cnames]
            + [f"{ax}.{k}" for ax in axes for k in INDICES] + [f"{ax}.shaped.{k}" for ax in axes for k in INDICES]
            + [f"{ax}.overshoot_pct" for ax in axes] + [f"{ax}.settling_s" for ax in axes]
            + ["peak_v", "total_variation_v"])
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in doc["runs"]:
            tr = r.get("tracking") or {}
            f0 = (r.get("faults") or [{}])[0]
            row = [r["id"], r["controller"], r["point"] or "", r["rig"], "" if r["draw"] is None else r["draw"],
                   r["status"] or "not run", r.get("inside_limits", ""), r.get("reached", ""),
                   r.get("exit_reason", ""), f0.get("kind", ""), f0.get("t", ""), "; ".join(r.get("failed", [])),
                   index_value(tr, plan.spec.index, axes)]
            row += [draw_vals.get(r["draw"], {}).get(n, "") for n in pnames]
            row += [point_vals.get(r["point"], {}).get(n, "") for n in cnames]
            row += [(tr.get(ax) or {}).get(k) for ax in axes for k in INDICES]
            row += [((tr.get(ax) or {}).get("shaped") or {}).get(k) for ax in axes for k in INDICES]
            row += [((r.get("steps") or {}).get(ax) or {}).get("overshoot_pct") for ax in axes]
            row += [((r.get("steps") or {}).get(ax) or {}).get("settling_s") for ax in axes]
            row += [(r.get("voltages") or {}).get("peak_v"), (r.get("voltages") or {}).get("total_variation_v")]
            w.writerow(["" if v is None else v for v in row])


def _g(v, fmt: str = ".4g") -> str:
    return "–" if v is None else format(v, fmt)


def _share(k: int, n: int) -> str:
    return f"{k}/{n}" if n else "–"


def box_plots(doc: dict, plan: Plan, fig_dir: Path) -> list[str]:
    """One PNG per judged axis: ISE, IAE, ITAE, RMSE over the passing draws, a box per controller
    (per point, for a tuning sweep: its ten best), the nominal run marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    groups = list(doc["groups"])
    if doc["best"] is not None:
        groups = doc["best"]["ranking"][:10]
    written = []
    for ax in plan.index_axes:
        fig, axs = plt.subplots(1, 4, figsize=(4 + 1.1 * len(groups) * 2, 4.2), squeeze=False)
        for k, sub in zip(INDICES, axs[0]):
            data, nominal, labels = [], [], []
            for gname in groups:
                key = "point" if plan.spec.tuning else "controller"
                rs = [r for r in doc["runs"] if r[key] == gname and r["status"] is not None]
                vals = [r["tracking"][ax][k] for r in rs if r["draw"] is not None and r["status"] == "passed"
                        and (r["tracking"].get(ax) or {}).get(k) is not None]
                nom = next((r for r in rs if r["draw"] is None), None)
                data.append(vals)
                nominal.append((nom["tracking"].get(ax) or {}).get(k) if nom and nom["status"] == "passed" else None)
                failed = sum(1 for r in rs if r["draw"] is not None and r["status"] != "passed")
                labels.append(gname + (f"\n{failed} failed" if failed else ""))
            pos = list(range(1, len(groups) + 1))
            sub.boxplot([d if d else [math.nan] for d in data], positions=pos, whis=(5, 95), showfliers=True)
            xs = [p for p, v in zip(pos, nominal) if v is not None]
            sub.plot(xs, [v for v in nominal if v is not None], "r^", label="nominal rig")
            sub.set_xticks(pos)
            sub.set_xticklabels(labels, rotation=45, ha="right", fontsize=8)
            sub.set_title(f"{ax} {k.upper()}")
            sub.grid(True, axis="y", alpha=0.3)
        axs[0][0].legend(fontsize=8, loc="best")
        fig.suptitle(f"{plan.spec.name}: {ax}, passing draws (whiskers 5-95 %)", fontsize=10)
        fig.tight_layout()
        p = fig_dir / f"box-{ax}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(f"figures/{p.name}")
    return written


def markdown(doc: dict, plan: Plan, figures: list[str]) -> str:
    spec = plan.spec
    ex = doc["execution"]
    n_runs = len(doc["runs"])
    n_failed = sum(1 for r in doc["runs"] if r["status"] == "failed")
    title = "robustness" if spec.tuning is None else f"tuning of {spec.controllers[0][0]}"
    out = [f"# Sweep `{spec.name}`: {title} on {spec.experiment[0]}", ""]
    out.append(f"Seed {spec.seed}; nominal rig `{shown_path(plan.nominal_path)}` ({plan.model}); "
               f"{len(plan.draws)} draws around it; {plan.duration_s:g} s flights; index `{spec.index}` "
               f"(lower is better; judged axes: {', '.join(plan.index_axes)}).  {n_runs} runs, {n_failed} failed; "
               f"{ex.get('where', '?')}, {ex.get('tasks_wall_s', 0):.1f} s.")
    if doc["interrupted"] or doc["missing"]:
        out.append("")
        out.append(f"**Interrupted: {len(doc['missing'])} of {n_runs} runs did not finish; what follows is what did.**")
    rd = doc["refused_draws"]
    out.append("")
    out.append(f"Non-physical draws refused and drawn again: {rd['total']}" + (
        " (" + "; ".join(f"{k}: {v}" for k, v in rd["by_reason"].items()) + ")." if rd["total"] else "."))
    out.append("")
    out.append("A run passed when it stayed inside the safety limits (no fault, exit 0) and reached its references "
               "(held at the end on every judged axis; \"not judged\" when the input last changed less than 5 s "
               "before the end).  Spreads are over the draws that passed; failed runs are counted and named, "
               "never averaged in.  The controllers designed from the nominal rig and never saw a draw.")
    if spec.params and plan.draws:
        out += ["", "## Parameters drawn", "", "| parameter | nominal | distribution | spread |", "|---|---|---|---|"]
        for p in spec.params:
            amount = f"{p.spread_abs:g} (absolute)" if p.spread_abs is not None else f"{100 * p.spread:.3g} %"
            out.append(f"| {p.name} | {p.nominal:g} | {p.distribution} | {amount} |")
    axes = plan.index_axes
    if spec.tuning is None:
        out += ["", "## Controllers", "",
                f"| controller | nominal rig | inside limits | reached references | passed | `{spec.index}` median "
                f"[5 %, 95 %] over passing draws | worst draw |", "|---|---|---|---|---|---|---|"]
        for label, g in doc["groups"].items():
            nom = g["nominal"]
            nom_s = "–" if nom is None else ("passed" if nom["status"] == "passed" else "**FAILED**")
            passed = _share(g["passed"], g["done"])
            if g["failed_on_every_draw"]:
                passed = f"**FAILED on every draw** ({passed})"
            sp = g["index_spread"]
            sp_s = "– (no draw passed)" if sp is None else f"{_g(sp['median'])} [{_g(sp['p5'])}, {_g(sp['p95'])}]"
            w = g["worst"]
            if w is None:
                w_s = "–"
            elif w["failed"]:
                w_s = f"{w['rig']} FAILED: {w['why']}" + (f" ({w['deviations']})" if w.get("deviations") else "")
            else:
                w_s = f"{w['rig']}: {_g(w['value'])}" + (f" ({w['deviations']})" if w.get("deviations") else "")
            out.append(f"| {label} | {nom_s} | {_share(g['inside_limits'], g['done'])} | "
                       f"{_share(g['reached'], g['judged']) if g['judged'] else 'not judged'} | {passed} | "
                       f"{sp_s} | {w_s} |")
        for label, g in doc["groups"].items():
            out += ["", f"### {label}", ""]
            if g["failures"]["runs"]:
                out.append("Failed: " + "; ".join(f"{k} x{v}" for k, v in g["failures"]["by_reason"].items()) + ".")
                out.append("")
                for f in g["failures"]["runs"][:20]:
                    out.append(f"- `{f['run']}`: {f['why']}")
                if len(g["failures"]["runs"]) > 20:
                    out.append(f"- ... and {len(g['failures']['runs']) - 20} more (sweep.csv)")
                out.append("")
            if g["spread"] is None:
                out.append("No spread: no draw passed." if g["draws"] else "No draws.")
                continue
            out += ["| axis | index | median | 5 % | 95 % | min | max | n |", "|---|---|---|---|---|---|---|---|"]
            for ax in axes:
                for k in INDICES:
                    s = g["spread"][ax][k]
                    if s is not None:
                        out.append(f"| {ax} | {k.upper()} | {_g(s['median'])} | {_g(s['p5'])} | {_g(s['p95'])} | "
                                   f"{_g(s['min'])} | {_g(s['max'])} | {s['n']} |")
    else:
        t = spec.tuning
        out += ["", "## Tuning", "",
                f"{t.mode} over {', '.join(p.name for p in t.params)}: {len(plan.points)} points, each on the nominal "
                f"rig" + (f" and the {len(plan.draws)} draws" if plan.draws else "") +
                f"; a point's score is the {t.by} of `{spec.index}` over its runs, and a point with a failed run "
                f"has none."]
        b = doc["best"]
        out.append("")
        if b is None:
            out.append("**No point passed on every run: no best point.**")
        else:
            out.append(f"Best: **{b['point']}** ({', '.join(f'{k} = {v:.4g}' if isinstance(v, float) else f'{k} = {v}' for k, v in b['params'].items())}), "
                       f"score {_g(b['score'])}; written as a ready config: `best.toml`.")
        out += ["", "| rank | point | " + " | ".join(p.name for p in t.params) + " | passed | score |",
                "|---|---|" + "---|" * len(t.params) + "---|---|"]
        order = (b["ranking"] if b else []) + [p.name for p in plan.points if doc["groups"][p.name]["score"] is None]
        for i, name in enumerate(order[:50]):
            g = doc["groups"][name]
            vals = " | ".join(_g(g["params"][p.name]) if isinstance(g["params"][p.name], float)
                              else str(g["params"][p.name]) for p in t.params)
            rank = str(i + 1) if g["score"] is not None else "–"
            out.append(f"| {rank} | {name} | {vals} | {_share(g['passed'], g['done'])} | "
                       f"{_g(g['score']) if g['score'] is not None else 'FAILED'} |")
        if len(order) > 50:
            out.append(f"| ... | {len(order) - 50} more in sweep.csv | |")
    if figures:
        out += ["", "## Box plots", ""] + [f"![{f}]({f})" for f in figures]
    out += ["", "## Reproducing one run", "",
            "From this directory, each run's `reproduce` line in sweep.json (for instance",
            f"`{doc['runs'][0]['reproduce']}`) flies it again with `heli-hil run`, from the files here.", ""]
    return "\n".join(out)


def write_best(doc: dict, plan: Plan, out: Path) -> None:
    b = doc["best"]
    if b is None:
        return
    text = plan.files[f"configs/{plan.spec.controllers[0][0]}-{b['point']}.toml"]
    body = text.split("\n", 1)[1] if text.startswith("#") else text
    header = (f"# The best point of heli-hil sweep {plan.spec.name!r} (seed {plan.spec.seed}): {b['point']}, "
              f"{plan.spec.tuning.by} {plan.spec.index} = {b['score']:.6g}\n"
              f"# {', '.join(f'{k} = {v!r}' for k, v in b['params'].items())}\n")
    (out / "best.toml").write_text(header + body)


def write_all(doc: dict, plan: Plan, out: Path) -> None:
    (out / "sweep.json").write_text(json.dumps(finite(doc), indent=1, allow_nan=False, default=_jsonable) + "\n")
    write_csv(doc, plan, out / "sweep.csv")
    figures = []
    if any(r["status"] is not None for r in doc["runs"]):
        figures = box_plots(doc, plan, out / "figures")
    (out / "sweep.md").write_text(markdown(doc, plan, figures))
    write_best(doc, plan, out)


def _jsonable(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def finite(x):
    """JSON has no NaN: a figure that does not exist is null."""
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
