"""``comparison.md`` and the findings: tables generated from the runs, beside the paper's Table 4."""
from __future__ import annotations

import math

from .table4 import INDICES, PAPER_COLUMNS, TABLE4, consistency, conventions

DEFINITIONS = {
    "error": "e = R - y: R the experiment's reference input (the paper's definition, eqs. 8-11); "
             "'shaped': R replaced by the shaped reference the controller followed",
    "ise": "int e^2 dt (rad^2 s)", "iae": "int |e| dt (rad s)", "itae": "int (t - t0) |e| dt (rad s^2)",
    "rmse": "sqrt(mean e_k^2) over the samples (rad)",
    "integration": "trapezoid rule over the logged ticks",
    "window": "from the experiment's index_from_s (the steps; the take-off and hover are not counted) to "
              "the end; travel from when the travel loop takes over",
    "pitch_while_travel_flies": "the pitch reference is the travel loop's own output (no pitch input exists)",
    "overshoot_pct": "largest excursion past the new value, % of the step (steps of the reference input)",
    "settling_s": "time from the step to the last exit from +-2 % of the step around the new value",
    "total_variation_v": "sum |dV_f| + sum |dV_b| over the window",
    "held": "over the last second, |R - y| within 10 % of the input's span + 0.01 rad",
}


def _f(v, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}"


def _status(r: dict) -> str:
    return "**FAILED**: " + "; ".join(r["failed"]) if r["failed"] else "ok"


def _by(results, rig, exp):
    return [r for r in results if r["job"]["rig"] == rig and r["job"]["experiment"] == exp]


def _tr(r, axis, shaped=False):
    t = (r["summary"].get("tracking") or {}).get(axis) or {}
    return (t.get("shaped") or {}) if shaped else t


def ours_for_table4(results, rig) -> dict:
    """Paper column -> axis -> our indices on the attitude experiment of ``rig``."""
    out = {}
    for col, label in PAPER_COLUMNS.items():
        for r in _by(results, rig, "paper-attitude"):
            if r["job"]["controller"] == label and not r["failed"]:
                out[col] = {ax: {k: _tr(r, ax).get(k) for k in INDICES} for ax in ("elevation", "pitch")}
    return out


def findings(results, rigs) -> list[str]:
    """Statements generated from the numbers: do the paper's conclusions hold here, and where not, why.

    A statement whose figures do not all exist (an empty window, a missing controller) is left out."""
    return [line for make in _FINDINGS for line in make(results, rigs)]


def _failed_runs(results, rigs) -> list[str]:
    failed = [r["job"]["key"] + ": " + "; ".join(r["failed"]) for r in results if r["failed"]]
    return ["Runs that failed (marked in every table and plot, never averaged in): " + "; ".join(failed) + "."] \
        if failed else []


_PAPER_BSC_OVER_ADRC = TABLE4["BSC"]["elevation"]["ise"] / TABLE4["ADRC"]["elevation"]["ise"]


def _bsc_vs_adrc(where, rs):
    a, b = rs["adrc"], rs["backstepping"]
    ratio = _tr(b, "elevation")["ise"] / _tr(a, "elevation")["ise"]
    shaped = _tr(b, "elevation", True)["ise"] / _tr(a, "elevation", True)["ise"]
    pa, pb = a["summary"]["design"]["elevation"], b["summary"]["design"]["elevation"]
    slow_b = max(p[0] for p in pb["error_poles"])

    def verdict(x):
        return "holds" if x > 1.5 else ("is reversed" if x < 1 / 1.5 else "does not hold (they are close)")
    return (f"{where}: BSC/ADRC elevation ISE is {ratio:.2f} against the reference input (the paper: "
            f"{_PAPER_BSC_OVER_ADRC:.1f}) and {shaped:.2f} against the shaped reference: the paper's 'ADRC has "
            f"smaller error energy than BSC' {verdict(ratio)} on its own definition and {verdict(shaped)} on the "
            f"shaped one.  The reference input's figures sit on the floor of the shaper's own lag (the 'shaper "
            f"lag alone' row), which squeezes every ratio towards 1.  Here ADRC's closed-loop poles sit at "
            f"{pa['controller_poles_s'][0]:.2g} rad/s (double), backstepping's slowest error pole at "
            f"{slow_b:.2g} rad/s: the gap that remains is the tunings'; the paper gives no gains to reproduce its own.")


TIE = 0.02   # two figures within 2 % of each other are a tie, not a win


def _adrc_flc_vs_bsc(where, rs):
    a, b = rs["adrc"], rs["backstepping"]
    name = "fuzzy-narrow" if "fuzzy-narrow" in rs else "fuzzy"
    fl = rs[name]

    def below(x, ax, k):
        return _tr(x, ax)[k] < (1 - TIE) * _tr(b, ax)[k]
    cells = [(ax, k) for ax in ("elevation", "pitch") for k in INDICES]
    both = sum(1 for ax, k in cells if below(a, ax, k) and below(fl, ax, k))
    adrc = sum(1 for ax, k in cells if below(a, ax, k))
    flc = sum(1 for ax, k in cells if below(fl, ax, k))
    return (f"{where}: ADRC and FLC ({name}) both below BSC on {both} of 8 measures (ADRC alone on {adrc}, FLC "
            f"alone on {flc}; differences under {TIE:.0%} count as ties); the paper's 'the performance measures of "
            f"the ADRC along with an FLC are smaller than the BSC' {'holds' if both > 4 else 'does not hold'} here.")


def _narrow_vs_wide(where, rs):
    w, n = rs["fuzzy"], rs["fuzzy-narrow"]
    better = [f"{ax} {k.upper()}" for ax in ("elevation", "pitch") for k in ("ise", "iae")
              if _tr(n, ax)[k] < _tr(w, ax)[k]]
    ew, en = _tr(w, "elevation")["ise"], _tr(n, "elevation")["ise"]
    gains = ""
    kw, kn = (_fuzzy_kp(x) for x in (w, n))
    if kw is not None and kn is not None:
        gains = (f" Narrower sets make a steeper map (small-signal elevation gain narrow {kn:.3g} vs wide "
                 f"{kw:.3g} V/rad), so which wins is a question of gain against noise, not of the sets' names.")
    verdict = "holds here" if len(better) >= 3 else ("is reversed here" if len(better) <= 1 else "is a draw here")
    return (f"{where}: narrow vs wide fuzzy sets, elevation ISE {en:.4g} vs {ew:.4g}; the narrow case is better "
            f"on {len(better)} of 4 (ISE, IAE on both axes){': ' + ', '.join(better) if better else ''}; the paper's "
            f"finding that the narrow case is better {verdict}.{gains}")


def _fuzzy_kp(r):
    d = r["summary"]["design"]["elevation"]
    for k in ("small_signal_kp_v_per_rad", "kp_v_per_rad"):
        if isinstance(d.get(k), (int, float)):
            return d[k]
    return None


def _shaper_share(where, rs):
    lag = next(iter(rs.values()))["shaper_lag"]["elevation"]["ise"]
    parts = ", ".join(f"{c} {100 * lag / _tr(r, 'elevation')['ise']:.0f} %" for c, r in rs.items())
    return (f"{where}: the shaper's own lag behind the elevation step alone has ISE {lag:.4g} against the "
            f"reference input, as large a share of each controller's paper-definition figure as: {parts}.")


def _best(where, rs, left_out=()):
    def rank(ax, shaped):
        order = sorted(rs, key=lambda c: _tr(rs[c], ax, shaped)["ise"])
        return " < ".join(order)
    return (f"{where}: ISE ranking, reference input: elevation {rank('elevation', False)}; pitch "
            f"{rank('pitch', False)}. Against the shaped reference: elevation {rank('elevation', True)}; "
            f"pitch {rank('pitch', True)}." + (f" Left out (failed): {', '.join(left_out)}." if left_out else ""))


def _per_rig(results, rigs) -> list[str]:
    out = []
    for rig in rigs:
        runs = _by(results, rig, "paper-attitude")
        rs = {r["job"]["controller"]: r for r in runs if not r["failed"]}
        failed = [r["job"]["controller"] for r in runs if r["failed"]]
        if not rs:
            continue
        model = next(iter(rs.values()))["summary"].get("rig_model")
        where = f"On `{rig}` ({model}), attitude experiment"
        for make in (_bsc_vs_adrc, _adrc_flc_vs_bsc, _narrow_vs_wide, _shaper_share, _best):
            try:
                out.append(make(where, rs, failed) if make is _best else make(where, rs))
            except (TypeError, KeyError, ZeroDivisionError, ValueError, IndexError):
                continue   # a figure it needs does not exist here (a controller not flown, an empty window)
    return out


def _step_asymmetry(results, rigs) -> list[str]:
    """Elevation steps that overshoot much more going down than up, with the actuator headroom that explains it."""
    out = []
    for r in results:
        s = ((r.get("steps") or {}).get("elevation") or {}).get("summary") or {}
        up, down = s.get("overshoot_up_pct"), s.get("overshoot_down_pct")
        if r["failed"] or up is None or down is None or not (down > 20.0 and down > 1.5 * up):
            continue
        try:
            v_op = r["summary"]["design"]["v_op"]
            v_max = r["summary"]["safety"]["v_max"]
        except (KeyError, TypeError):
            continue
        out.append(f"`{r['job']['key']}`: elevation steps overshoot {down:.0f} % going down against {up:.0f} % going "
                   f"up. The supervisor's +-{v_max:g} V leaves {v_max - v_op:.1f} V above the {v_op:.2f} V hover to "
                   f"brake a fall, against {v_max + v_op:.1f} V below it to brake a rise (peak command "
                   f"{_f(r['voltages'].get('peak_v'), 3)} V): a fall is braked with less than half the authority.")
    return out


_FINDINGS = (_failed_runs, _per_rig, _step_asymmetry)


def markdown(results, rigs, experiments, fig_paths: dict) -> str:
    L = ["# heli-hil compare: the seed paper's controllers, fairly compared", "",
         "Every run is a lockstep `heli-hil run` of the same configs against the embedded virtual rig "
         "(deterministic). Indices (the paper's eqs. 8-11): "
         + "; ".join(f"**{k}** {v}" for k, v in DEFINITIONS.items() if k in ("ise", "iae", "itae", "rmse")) + ". "
         f"Error: {DEFINITIONS['error']}. Window: {DEFINITIONS['window']}. "
         f"{DEFINITIONS['integration'].capitalize()}. Ratios to ADRC are unit-free (below 1 is better than ADRC). "
         f"A failed run (a fault, or an axis {DEFINITIONS['held']} not met) is marked **FAILED** everywhere.", ""]
    for rig in rigs:
        rs_rig = [r for r in results if r["job"]["rig"] == rig]
        if not rs_rig:
            continue
        model = rs_rig[0]["summary"].get("rig_model")
        L += [f"## Rig `{rig}` (model `{model}`)", ""]
        for exp in experiments:
            rs = _by(results, rig, exp)
            if not rs:
                continue
            axes = rs[0]["index_axes"]
            w = _tr(rs[0], axes[0]).get("window_s")
            L += [f"### {exp}" + (f" (window {w[0]:.3g}-{w[1]:.3g} s)" if w else ""), ""]
            for shaped in (False, True):
                L.append("Against the " + ("shaped reference:" if shaped else "reference input (the paper's definition):"))
                L.append("")
                head = "| controller | " + " | ".join(f"{ax} {k.upper()}" for ax in axes for k in INDICES) + " | status |"
                L += [head, "|" + "---|" * (len(axes) * 4 + 2)]
                for r in rs:
                    L.append(f"| {r['job']['controller']} | "
                             + " | ".join(_f(_tr(r, ax, shaped).get(k)) for ax in axes for k in INDICES)
                             + f" | {_status(r)} |")
                lag = next((r["shaper_lag"] for r in rs if r.get("shaper_lag")), None)
                if not shaped and lag:
                    L.append("| *shaper lag alone* | " + " | ".join(_f((lag.get(ax) or {}).get(k)) for ax in axes
                                                                  for k in INDICES)
                             + " | the floor: the shaped reference against the input, no plant |")
                L.append("")
            base = next((r for r in rs if r["job"]["controller"] == "adrc" and not r["failed"]), None)
            if base:
                L += ["Ratio to ADRC (reference input):", "",
                      "| controller | " + " | ".join(f"{ax} {k.upper()}" for ax in axes for k in INDICES) + " |",
                      "|" + "---|" * (len(axes) * 4 + 1)]
                for r in rs:
                    cells = []
                    for ax in axes:
                        for k in INDICES:
                            a, v = _tr(base, ax).get(k), _tr(r, ax).get(k)
                            cells.append("-" if r["failed"] or not a or v is None else f"{v / a:.3g}")
                    L.append(f"| {r['job']['controller']} | " + " | ".join(cells) + " |")
                if exp == "paper-attitude" and axes[:2] == ["elevation", "pitch"]:
                    for col in ("FLC", "BSC"):
                        cells = [f"{TABLE4[col][ax][k] / TABLE4['ADRC'][ax][k]:.3g}" for ax in axes for k in INDICES]
                        L.append(f"| *paper's {col}* | " + " | ".join(cells) + " |")
                L.append("")
            L += ["Step responses (reference input steps in the window; 'unsettled': still outside the 2 % band when "
                  "the response window closed, at the next change or disturbance; an overshoot of one encoder count "
                  "is 1.2 % of the pitch step), voltages over the whole window:", "",
                  "| controller | axis | steps | overshoot up / down % | 2 % settling up / down s | peak V | "
                  "voltage total variation V | std(V_f + V_b) V | status |", "|---|---|---|---|---|---|---|---|---|"]
            for r in rs:
                v = r["voltages"]
                for i, ax in enumerate(axes):
                    s = (r["steps"].get(ax) or {}).get("summary") or {}
                    volts = (f"{_f(v.get('peak_v'), 3)} | {_f(v.get('total_variation_v'), 4)} | "
                             f"{_f(v.get('sum_std_v'), 3)}") if i == 0 else '" | " | "'
                    def settle(key, direction):
                        if not any(st["direction"] == direction for st in (r["steps"].get(ax) or {}).get("steps", [])):
                            return "-"
                        return "unsettled" if s.get(key) is None else _f(s.get(key), 3)
                    L.append(f"| {r['job']['controller']} | {ax} | {s.get('steps', 0)} | "
                             f"{_f(s.get('overshoot_up_pct'), 3)} / {_f(s.get('overshoot_down_pct'), 3)} | "
                             f"{settle('settling_up_s', 'up')} / {settle('settling_down_s', 'down')} | "
                             f"{volts} | {_status(r)} |")
            L.append("")
            holds = [(r, r["voltages"].get("hold")) for r in rs if r["voltages"].get("hold")]
            if holds:
                h0 = holds[0][1]
                L += [f"Hold: the voltages over the last {h0['to_s'] - h0['from_s']:.3g} s ({h0['from_s']:.3g}-"
                      f"{h0['to_s']:.3g} s), no input or disturbance changing in them (a quiet hold moves them only "
                      "by the encoders' counts through the gains):", "",
                      "| controller | std(V_f + V_b) V | std(V_f - V_b) V | status |", "|---|---|---|---|"]
                L += [f"| {r['job']['controller']} | {_f(h['sum_std_v'], 3)} | {_f(h['diff_std_v'], 3)} | "
                      f"{_status(r)} |" for r, h in holds]
                L.append("")
            figs = fig_paths.get((rig, exp), [])
            if figs:
                L.append("Figures: " + ", ".join(f"[{p}]({p})" for p in figs))
                L.append("")
    L += ["## What each controller reads (is the comparison fair?)", "",
          "Every controller flies the same loop, rate, shaped references, supervisor (clamp, slew) and rig; each is "
          "told the voltage actually applied. What differs is what each law reads:", "",
          "| controller | inputs | rate filter |", "|---|---|---|"]
    seen = set()
    for r in results:
        c = r["job"]["controller"]
        if c in seen or not r["summary"]:
            continue
        seen.add(c)
        est = r["summary"].get("estimator") or {}
        L.append(f"| {c} | {r['summary']['design'].get('inputs')} | "
                 f"{_f(est.get('rate_filter_hz'), 3)} Hz, zeta {_f(est.get('rate_filter_zeta'), 3)} |")
    L += ["", "## The paper's Table 4, and its units", "",
          "| index | " + " | ".join(f"{c} {ax}" for c in TABLE4 for ax in ("elevation", "pitch")) + " |",
          "|---|" + "---|" * 6]
    for k in INDICES:
        L.append(f"| {k.upper()} | " + " | ".join(_f(TABLE4[c][ax][k]) for c in TABLE4 for ax in ("elevation", "pitch")) + " |")
    L += ["", "The paper states neither units nor window nor step. Our attitude-experiment figures "
          "(the paper's FLC column is our `fuzzy-narrow`) converted to each plausible convention, and how far "
          "the paper's figures are from them (a factor; 1 is a match):", "",
          "| rig | convention | cells within 2x | median factor | worst factor | reproduces? |",
          "|---|---|---|---|---|---|"]
    for rig in rigs:
        ours = ours_for_table4(results, rig)
        if not ours:
            L.append(f"| {rig} | (no paper-attitude runs in this comparison) | | | | |")
            continue
        for c in conventions(ours):
            L.append(f"| {rig} | {c['convention']} | {c['within_2x']} of {c['cells']} | {_f(c['median_factor'], 3)} | "
                     f"{_f(c['worst_factor'], 3)} | {'yes' if c['reproduces'] else 'no'} |")
    L += ["", "Table 4 checked against itself.  Read as its name says (RMSE = sqrt(ISE / T)), one error signal "
          "over one window has RMSE^2 = ISE / T and IAE <= sqrt(T ISE) = ISE / RMSE, in any units, for integrals "
          "and for sums alike.  Read as eq. 11 is printed (RMSE = int e^2 / n dt = ISE / n), the sample count is "
          "n = ISE / RMSE and the IAE needs a sample step of at least IAE^2 / (n ISE):", "",
          "| column | window ISE/RMSE^2 | IAE | largest IAE possible | consistent | printed reading: samples n | "
          "sample step needed (s) | ITAE/IAE (s) |", "|---|---|---|---|---|---|---|---|"]
    for c in consistency():
        L.append(f"| {c['column']} | {_f(c['implied_window'], 3)} | {_f(c['iae'])} | {_f(c['iae_max'], 3)} | "
                 f"{'yes' if c['consistent'] else '**no**'} | {_f(c['printed_samples'], 3)} | "
                 f"{_f(c['printed_min_step_s'], 3)} | {_f(c['itae_over_iae_s'], 3)} |")
    bad = [c["column"] for c in consistency() if not c["consistent"]]
    steps = [c["printed_min_step_s"] for c in consistency()]
    ns = [c["printed_samples"] for c in consistency()]
    L += ["", (f"Under the first reading {len(bad)} of 6 columns ({', '.join(bad)}) cannot come from one error "
               f"signal over one window; under the printed one each column rests on {min(ns):.2g} to {max(ns):.2g} "
               f"samples taken at least {min(steps):.2g} to {max(steps):.3g} s apart, and the controllers of one "
               "experiment would have been "
               "sampled differently.  Neither reading reproduces Table 4's magnitudes; its ratios are compared above."
               if bad else "Every column is self-consistent."), "", "## Findings", ""]
    L += [f"- {line}" for line in findings(results, rigs)]
    L.append("")
    return "\n".join(L)
