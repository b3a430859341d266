"""Monte Carlo report: Tables 3.2-3.4 beside the thesis's, findings, figures (md + HTML).

Tables 3.2-3.4 hold the thesis's algorithm where the campaign ran it
(``CampaignConfig.thesis``; else the campaign's own algorithm, said in the title), each
cell with its 95 % interval (Wilson for proportions, percentile bootstrap over the runs
for RMSE and means) beside the thesis's value (``scenarios.THESIS_TABLE_3_*``); a cell
whose interval excludes the thesis's value is marked and explained in a sentence
(``thesis_cells``, ``difference_sentences``). Our additions (margins, P(safe), the lander
truth) are a table of their own, labelled as ours. The figures are
``plotting.campaign_figures``'s.
"""
from __future__ import annotations

import html
import math
import os

import numpy as np

from .hazards import STRATEGIES, THESIS_STRATEGIES
from .scenarios import THESIS_TABLE_3_2, THESIS_TABLE_3_3, THESIS_TABLE_3_4

__all__ = ["write_report", "findings", "thesis_cells", "difference_sentences", "too_few_runs", "CAUSES",
           "EXCLUDED_MARK", "MIN_RUNS_COMPARE",
           "THESIS_HALF_UNIT"]

# the thesis's tables list the strategies in this order
_ORDER = tuple(STRATEGIES)
_THESIS_INDEX = {s: i for i, s in enumerate(THESIS_STRATEGIES)}


def _label(name: str) -> str:
    return STRATEGIES[name].label if name in STRATEGIES else name


def _f(v, fmt="{:.1f}"):
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def _strategies(summary, ours=False):
    """The summary keys of the thesis tables' columns (``ours=False``: all but ``ours:*``),
    or of our table (``ours=True``), in the thesis's order first."""
    seen = []
    for t in summary.values():
        for s in t:
            if s not in seen and s.startswith("ours:") == ours:
                seen.append(s)
    return [s for s in _ORDER if s in seen] + [s for s in seen if s not in _ORDER]


#: a cell of Tables 3.2-3.4 whose 95 % interval excludes the thesis's value
EXCLUDED_MARK = "✗"
#: half the last printed digit of the thesis's values (Table 3.2 roughness and slope,
#: 3.3, 3.4): a thesis value stands for this much either side of it, and is excluded
#: only when that whole range lies outside our interval
THESIS_HALF_UNIT = {("3.2", "roughness"): 0.005, ("3.2", "slope"): 0.05, ("3.3", None): 0.5, ("3.4", None): 0.05}

#: fewest runs a cell needs to be compared with the thesis: below it a Wilson interval spans
#: most of [0, 100] % and a percentile bootstrap of a handful of values collapses onto them
#: (2 runs gave "0.9 [0.9-0.9]"), so an exclusion would say nothing
MIN_RUNS_COMPARE = 10

#: the campaign the causes were found with (``docs/montecarlo/experiments.py``)
CAUSES_CAMPAIGN = "found by experiment with 50 runs per terrain, seed 0 (docs/montecarlo/experiments.py)"

#: causes established by experiment (issue 27; the experiments and their figures are in
#: the README's Monte Carlo section), keyed ``(table, terrain, column)``; terrain ``None``
#: applies to every terrain. A sentence is printed only for a cell that is excluded, and
#: for Tables 3.3-3.4 only where the cell is the thesis's algorithm.
_NOT_RUNS = ("Not the run count: with another noise seed (1) and 150 runs (intervals about 40 % narrower) the "
             "thesis's value is still outside.")
_RMSE_TERRAIN = ("Our terrain, not the noise nor the run count: without range noise (0 instead of 0.02 m, same "
                 "seeds) this RMSE changes by at most 0.5 m, and with noise seed 1 and 150 runs by at most 0.5 m "
                 "(and still excludes the thesis's value); it is where our reconstructed terrain's clear ground "
                 "lies round the zone's centre (the terrain generator's other seed, terrain_seed 1, moves it by "
                 "up to 1.2 m on rough and 4.4 m on lunar-rough).")


def _ls_rmse_below(seed1: str, noise0: str) -> str:
    return (f"Not the run count nor the noise: with noise seed 1 and 150 runs it is {seed1}, without range noise "
            f"{noise0}, both below the thesis's; our LS misses land nearer the zone than the thesis's.")


def _noise_misses(where: str, noise0: str, seed1: str) -> str:
    return (f"The noise-made misses of Table 3.3{where}: without range noise (same seeds) it falls to {noise0}; "
            f"with noise seed 1 and 150 runs it is {seed1}, still above the thesis's.")


CAUSES: dict[tuple[str, str | None, str], str] = {
    ("3.2", None, "roughness"): (
        "Our terrain, not the sensor: without range noise (0 instead of 0.02 m, same seeds) our mean roughness "
        "moves by at most 0.003 m, and with the terrain generator's other seed (terrain_seed 1) by at most "
        "0.002 m; it is the deterministic relief of our reconstruction (the mounds' ridges, the scaled LOLA "
        "crops and their texture), not the thesis's DEMs."),
    ("3.2", None, "slope"): (
        "Our terrain, not the sensor: without range noise the mean slope is unchanged to 0.1 deg; the terrain "
        "generator's other seed moves it by up to 1.1 deg (rough)."),
    ("3.3", None, "ls"): (
        "The range noise on our terrain: without range noise (same seeds) LS lands in the zone in 50 of 50 runs "
        "on every thesis terrain, so its misses are cells outside the zone whose noisy slope and roughness "
        "cost less than the zone's. " + _NOT_RUNS),
    ("3.3", "steep", "ls"): (
        "The run count, here: with noise seed 1 and 150 runs LS reaches 83 % [77–88], which holds the thesis's "
        "88 %; without range noise it lands in the zone in 50 of 50 runs."),
    ("3.3", "lunar-smooth", "ls+dtnr"): (
        "The range noise and our rock layout: without range noise (same seeds) LS+DTNR lands in the zone in 50 "
        "of 50 runs; with noise its misses (seed 0) all go to one clear patch about 45 m west of the zone's "
        "centre, as far from the few detected rocks as the zone; with the terrain generator's other seed "
        "(terrain_seed 1) it lands in the zone in 0 of 50. " + _NOT_RUNS),
    ("3.4", "steep", "ls"): (
        "Our terrain: without range noise (same seeds) LS lands in the zone every time and its RMSE is still "
        "7.4 m, and 8.3 m [7.8–8.7] with noise seed 1 over 150 runs: LS's optimum on our mounds lies about "
        "7 m from the zone's centre."),
    ("3.4", "rough", "ls"): _ls_rmse_below("12.2 m [9.1–15.4]", "7.3 m"),
    ("3.4", "lunar-steep", "ls"): _ls_rmse_below("8.5 m [7.6–9.3]", "9.3 m"),
    ("3.4", "lunar-smooth", "ls"): _noise_misses("", "7.4 m", "42.8 m [39.7–45.8]"),
    ("3.4", "lunar-smooth", "ls+dtnr"): _noise_misses(" (the patch 45 m west)", "6.6 m", "19.2 m [15.8–22.2]"),
    ("3.4", "lunar-smooth", "ls+dtns"): (
        "Not established: with noise seed 1 and 150 runs it is 4.7 m [1.1–7.4], which holds the thesis's "
        "5.4 m (a few runs at the zone's edge dominate it); the terrain generator's other seed gives 5.8 m."),
    ("3.4", None, "ls+dtnr"): _RMSE_TERRAIN,
    ("3.4", None, "ls+dtns"): _RMSE_TERRAIN,
    ("3.4", None, "ls+dtnr+dtns"): _RMSE_TERRAIN,
}


def thesis_cells(summary) -> list[dict]:
    """Every cell of Tables 3.2-3.4 that has a thesis value, ours beside it.

    Returns
    -------
    list of dict
        ``table`` ("3.2", "3.3", "3.4"), ``terrain``, ``column`` (``roughness``, ``slope``
        or the strategy), ``ours``, ``lo``, ``hi`` (the 95 % interval, in the thesis's
        unit: m, deg, %), ``thesis``, ``n`` (runs), ``algorithm`` and ``excluded``
        (the thesis's value, widened by ``THESIS_HALF_UNIT``, lies wholly outside
        ``[lo, hi]``), ``compared`` (at least ``MIN_RUNS_COMPARE`` runs: a cell of fewer
        is never excluded).

    Examples
    --------
    >>> v = {"n": 50, "safe_probability": 0.3, "safe_probability_ci95": [0.19, 0.44], "rmse_m": 9.0,
    ...      "rmse_m_ci95": [8.0, 10.0], "algorithm": "thesis"}
    >>> [(c["table"], c["excluded"]) for c in thesis_cells({"lunar-smooth": {"ls": v}}) if c["table"] != "3.2"]
    [('3.3', False), ('3.4', True)]
    """
    out = []

    def cell(table, t, col, ours, ci, th, n, algorithm):
        half = THESIS_HALF_UNIT.get((table, col), THESIS_HALF_UNIT.get((table, None), 0.0))
        lo, hi = (math.nan, math.nan) if ci is None else ci
        known = all(v is not None and math.isfinite(v) for v in (ours, lo, hi))
        compared = bool(known and n >= MIN_RUNS_COMPARE)
        out.append({"table": table, "terrain": t, "column": col, "ours": ours, "lo": lo, "hi": hi,
                    "thesis": th, "n": n, "algorithm": algorithm, "compared": compared,
                    "excluded": bool(compared and (th + half < lo or th - half > hi))})

    for t, by in summary.items():
        th2 = THESIS_TABLE_3_2.get(t)
        if th2 is not None and by:
            v = next(iter(by.values()))
            for col, key, th in (("roughness", "mean_roughness_m", th2[0]), ("slope", "mean_slope_deg", th2[1])):
                cell("3.2", t, col, v.get(key), v.get(key + "_ci95"), th, v["n"], "measurement")
        for i, s in enumerate(THESIS_STRATEGIES):
            v = by.get(s)
            if v is None or t not in THESIS_TABLE_3_3:
                continue
            ci = v["safe_probability_ci95"]
            cell("3.3", t, s, 100 * v["safe_probability"], [100 * ci[0], 100 * ci[1]], THESIS_TABLE_3_3[t][i],
                 v["n"], v.get("algorithm", "ours"))
            cell("3.4", t, s, v["rmse_m"], v["rmse_m_ci95"], THESIS_TABLE_3_4[t][i], v["n"] - v["n_no_safe_site"]
                 if "n_no_safe_site" in v else v["n"], v.get("algorithm", "ours"))
    return out


_WHAT = {"3.2": "Table 3.2", "3.3": "Table 3.3 (safe-landing probability)", "3.4": "Table 3.4 (RMSE)"}
_UNIT = {("3.2", "roughness"): (" m", "{:.3f}", "{:.2f}"), ("3.2", "slope"): (" deg", "{:.1f}", "{:.1f}"),
         ("3.3", None): (" %", "{:.0f}", "{:.0f}"), ("3.4", None): (" m", "{:.1f}", "{:.1f}")}


def difference_sentences(summary) -> list[str]:
    """One sentence for each cell of ``thesis_cells`` whose interval excludes the thesis's
    value, computed from the numbers, and the cause found by experiment (``CAUSES``) where
    there is one for that cell. Included cells get none."""
    out = []
    for c in thesis_cells(summary):
        if not c["excluded"]:
            continue
        unit, f_ours, f_th = _UNIT.get((c["table"], c["column"]), _UNIT.get((c["table"], None)))
        what = (f"mean {c['column']}" if c["table"] == "3.2" else _label(c["column"]))
        side = "above" if c["thesis"] > c["hi"] else "below"
        kind = "Wilson" if c["table"] == "3.3" else "bootstrap"
        text = (f"{_WHAT[c['table']]}, {what} on {c['terrain']}: ours {f_ours.format(c['ours'])}{unit} "
                f"[{f_ours.format(c['lo'])}–{f_ours.format(c['hi'])}] over {c['n']} runs, the thesis "
                f"{f_th.format(c['thesis'])}{unit}, {side} our 95 % {kind} interval.")
        v = summary[c["terrain"]].get(c["column"], {})
        out_n = round(v.get("n", 0) * (1 - v.get("safe_probability", 1.0)))
        if c["table"] == "3.3" and side == "above" and out_n and "n_outside_true_safe" in v:
            k = v["n_outside_true_safe"]
            text += (f" Of its {out_n} run{'s' * (out_n != 1)} without a target in the zone, {k} landed on ground "
                     "that is safe on the "
                     "reference DEM (footprint rule)" + (": a miss of the zone is not always a hazard." if k else "."))
        cause = None
        if c["table"] == "3.2" or c["algorithm"] == "thesis":
            cause = CAUSES.get((c["table"], c["terrain"], c["column"]), CAUSES.get((c["table"], None, c["column"])))
        out.append(text + (f" Cause, {CAUSES_CAMPAIGN}: {cause}" if cause else ""))
    return out


def too_few_runs(summary) -> str | None:
    """The sentence for cells left uncompared (fewer than ``MIN_RUNS_COMPARE`` runs), or None."""
    few = sorted({(c["terrain"], c["n"]) for c in thesis_cells(summary) if not c["compared"]})
    if not few:
        return None
    where = ", ".join(f"{t} ({n} run{'s' * (n != 1)})" for t, n in few)
    return (f"Not compared with the thesis: {where}; a cell needs at least {MIN_RUNS_COMPARE} runs (fewer give "
            "intervals that say nothing: run the campaign with --runs 50, the thesis's count).")


def _tables(summary):
    """(title, header, rows) for each table; cells are strings."""
    strats = _strategies(summary)
    ours = _strategies(summary, ours=True)
    algo = {v.get("algorithm", "ours") for by in summary.values() for k, v in by.items() if k in strats}
    whose = ("the thesis's algorithm: margin none, no P(safe)" if algo == {"thesis"}
             else "our algorithm as configured, not the thesis's: see the introduction")
    cells = {(c["table"], c["terrain"], c["column"]): c for c in thesis_cells(summary)}

    def mark(table, t, col):
        c = cells.get((table, t, col))
        return f" {EXCLUDED_MARK}" if c is not None and c["excluded"] else ""

    t2 = ("Table 3.2: mean roughness and slope (ours, measured by our pipeline [95 % bootstrap over the runs]; "
          f"thesis; {EXCLUDED_MARK} = the thesis's value outside our interval)",
          ["terrain", "roughness m (ours)", "roughness m (thesis)", "slope deg (ours)", "slope deg (thesis)"],
          [])
    for t, by in summary.items():
        any_s = next(iter(by.values()))
        th = THESIS_TABLE_3_2.get(t, (None, None))
        rlo, rhi = any_s.get("mean_roughness_m_ci95", (math.nan, math.nan))
        slo, shi = any_s.get("mean_slope_deg_ci95", (math.nan, math.nan))
        t2[2].append([t, f"{_f(any_s['mean_roughness_m'], '{:.3f}')} [{_f(rlo, '{:.3f}')}–{_f(rhi, '{:.3f}')}]"
                      + mark("3.2", t, "roughness"), _f(th[0], "{:.2f}"),
                      f"{_f(any_s['mean_slope_deg'])} [{_f(slo)}–{_f(shi)}]" + mark("3.2", t, "slope"), _f(th[1])])
    t3 = (f"Table 3.3: safe-landing probability, % of runs with the target in the safe zone, {whose} "
          f"(ours [95 % Wilson interval] / thesis; {EXCLUDED_MARK} = the thesis's value outside our interval)",
          ["terrain"] + [_label(s) for s in strats], [])
    t4 = (f"Table 3.4: RMSE of the target to the safe-zone centre, m, {whose} (ours [95 % bootstrap] / thesis; "
          f"{EXCLUDED_MARK} = outside)", ["terrain"] + [_label(s) for s in strats], [])
    t5 = (f"Ground truth (not in the thesis), {whose}: % of runs whose touchdown is safe on the reference "
          "DEM (footprint-plane slope and largest deviation within the tolerances) [95 % Wilson]",
          ["terrain"] + [_label(s) for s in strats], [])
    for t, by in summary.items():
        r3, r4, r5 = [t], [t], [t]
        for s in strats:
            v = by.get(s)
            i = _THESIS_INDEX.get(s)
            th3 = THESIS_TABLE_3_3.get(t, (None,) * 4)[i] if i is not None else None
            th4 = THESIS_TABLE_3_4.get(t, (None,) * 4)[i] if i is not None else None
            if v is None:
                r3.append("–"); r4.append("–"); r5.append("–")
                continue
            lo, hi = v["safe_probability_ci95"]
            r3.append(f"{100 * v['safe_probability']:.0f} [{100 * lo:.0f}–{100 * hi:.0f}] / {_f(th3, '{:.0f}')}"
                      + mark("3.3", t, s))
            lo, hi = v["rmse_m_ci95"]
            r4.append(f"{_f(v['rmse_m'])} [{_f(lo)}–{_f(hi)}] / {_f(th4)}" + mark("3.4", t, s))
            lo, hi = v["true_safe_rate_ci95"]
            r5.append(f"{100 * v['true_safe_rate']:.0f} [{100 * lo:.0f}–{100 * hi:.0f}]")
        t3[2].append(r3)
        t4[2].append(r4)
        t5[2].append(r5)
    t6 = (f"No safe site, {whose}: % of runs where the strategy found no eligible cell (not in the thesis)",
          ["terrain"] + [_label(s) for s in strats],
          [[t] + [f"{100 * by[s]['n_no_safe_site'] / by[s]['n']:.0f}" if s in by else "–" for s in strats]
           for t, by in summary.items()])
    tables = [t2, t3, t4, t5, t6]
    if ours:
        t7 = ("Ours, not the thesis's algorithm (our additions: margins, P(safe) and its guard, the psafe strategy, "
              "the lander truth), on the same measurements: [95 % intervals]",
              ["terrain", "ours", "in safe zone %", "RMSE m", "truly safe % (footprint rule)",
               "truly safe % (lander rule)", "no safe site %"], [])
        for t, by in summary.items():
            for s in ours:
                v = by.get(s)
                if v is None:
                    continue
                name = s[len("ours:"):]
                base, _, margin = name.partition("+margin:")
                cols = [t, f"{_label(base)}, margin {margin}" if margin else _label(base)]
                for key in ("safe_probability", "rmse_m", "true_safe_rate", "lander_true_safe_rate"):
                    lo, hi = v[key + "_ci95"]
                    k = 1.0 if key == "rmse_m" else 100.0
                    fmt = "{:.1f}" if key == "rmse_m" else "{:.0f}"
                    cols.append(f"{_f(k * v[key], fmt)} [{_f(k * lo, fmt)}–{_f(k * hi, fmt)}]")
                cols.append(f"{100 * v['n_no_safe_site'] / v['n']:.0f}")
                t7[2].append(cols)
        tables.append(t7)
    return tables


def _calibration_tables(calib):
    """(title, header, rows) of the P(safe) calibration (``montecarlo.calibration``)."""
    from .montecarlo import CALIBRATION_MIN_RUNS, CALIBRATION_TOLERANCE

    terr = [t for t in calib if t != "all"] + ["all"]
    t1 = ("Lander P(safe) calibration (issue 10): every designation's predicted P(safe) against the lander "
          "rule on the reference DEM without noise, at the touchdown point in the chosen orientation",
          ["terrain", "designations", "mean P(safe)", "observed safe %", "Brier",
           f"bins within ±{CALIBRATION_TOLERANCE:g} (of bins with ≥ {CALIBRATION_MIN_RUNS} runs)",
           "psafe designations truly safe % [95 % Wilson]", "psafe no safe site"], [])
    for t in terr:
        c = calib[t]
        judged = [b for b in c["bins"] if b["judged"]]
        good = sum(bool(b["within_tolerance"]) for b in judged)
        ps = c["psafe"]
        lo, hi = ps["rate_ci95"]
        t1[2].append([t, str(c["n"]), _f(c["mean_predicted"], "{:.3f}"), _f(100 * c["observed"]),
                      _f(c["brier"], "{:.4f}"), f"{good} / {len(judged)}",
                      (f"{100 * ps['rate']:.1f} [{100 * lo:.1f}–{100 * hi:.1f}] of {ps['n']}" if ps["n"] else "–"),
                      str(ps["no_safe_site"])])
    t2 = ("Reliability table: observed safe rate / mean predicted P(safe) (runs) per bin of predicted P(safe); "
          f"* = judged (≥ {CALIBRATION_MIN_RUNS} runs) and off by more than {CALIBRATION_TOLERANCE:g}",
          ["P(safe) bin"] + terr, [])
    for k, b0 in enumerate(calib["all"]["bins"]):
        row = [f"{b0['lo']:.2f}–{b0['hi']:.2f}"]
        for t in terr:
            b = calib[t]["bins"][k]
            if not b["n"]:
                row.append("–")
                continue
            flag = "*" if b["judged"] and not b["within_tolerance"] else ""
            row.append(f"{b['observed']:.3f} / {b['mean_predicted']:.3f} ({b['n']}){flag}")
        t2[2].append(row)
    return [t1, t2]


def findings(summary) -> list[str]:
    """The thesis's qualitative claims, checked against our numbers."""
    out = []
    comb, ls = "ls+dtnr+dtns", "ls"
    terr = [t for t, by in summary.items() if comb in by and ls in by]
    if terr:
        worse = [t for t in terr if summary[t][comb]["safe_probability"] < summary[t][ls]["safe_probability"]]
        if worse:
            out.append("The combined DTNR/DTNS strategy does **not** reach the safe-landing probability of "
                       f"terrain parameters alone on: {', '.join(worse)}.")
        else:
            out.append("The combined DTNR/DTNS strategy reaches at least the safe-landing probability of "
                       f"terrain parameters alone on every terrain run ({', '.join(terr)}).")
        if "lunar-smooth" in terr:
            c, l_ = summary["lunar-smooth"][comb], summary["lunar-smooth"][ls]
            clear = c["safe_probability_ci95"][0] > l_["safe_probability_ci95"][1]
            out.append(f"On lunar-smooth: {100 * c['safe_probability']:.0f} % against "
                       f"{100 * l_['safe_probability']:.0f} % for LS alone (thesis: 100 % against 42 %); "
                       + ("the 95 % intervals do not overlap, so it is clearly more." if clear else
                          "the 95 % intervals overlap, so the difference is not clear at this run count."))
    for t, by in summary.items():
        finite = {s: v["rmse_m"] for s, v in by.items() if not math.isnan(v["rmse_m"])}
        if not finite:
            continue
        best = min(finite, key=finite.get)
        th = THESIS_TABLE_3_4.get(t)
        th_best = THESIS_STRATEGIES[int(np.argmin(th))] if th else None
        out.append(f"Lowest RMSE on {t}: {_label(best)} ({finite[best]:.1f} m)"
                   + (f"; thesis: {_label(th_best)} ({min(th):.1f} m)." if th_best else "."))
    return out


def _md_table(title, header, rows):
    lines = [f"**{title}**", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _html_table(title, header, rows):
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<h3>{html.escape(title)}</h3>\n<table><tr>{h}</tr>{body}</table>"


def write_report(out_dir, summary, rows, scenarios, config, calibration=None) -> None:
    """``report.md``, ``report.html`` and the figures (``calibration``: the P(safe)
    tables of ``montecarlo.calibration``, when given)."""
    from .plotting import campaign_figures

    tables = _tables(summary) + (_calibration_tables(calibration) if calibration else [])
    finds = findings(summary)
    figs = campaign_figures(out_dir, rows, scenarios)
    n_runs = config.runs
    n_rows = len(config.row_keys())
    intro = (f"{len(summary)} terrain(s) x {n_runs} run{'s' * (n_runs != 1)} x {n_rows} designation"
             f"{'s' * (n_rows != 1)} per run; "
             f"master seed {config.seed}; lidar {config.lidar.samples} x {config.lidar.samples} rays "
             f"at {config.lidar.altitude_m:g} m, range noise {config.lidar.range_sigma_m:g} m; "
             f"footprint {config.hda.footprint.size_m:g} m, tolerances {config.hda.thresholds.slope_deg:g} deg "
             f"and {config.hda.thresholds.roughness_m:g} m; distance cost '{config.hda.distance_form}'; "
             f"position dispersion {config.position_sigma_m:g} m, attitude "
             f"{np.rad2deg(config.attitude_sigma_rad):g} deg (1 sigma); lidar "
             f"{np.rad2deg(config.lidar.off_nadir_rad):g} deg off nadir, mirror-angle noise "
             f"{np.rad2deg(config.lidar.angle_sigma_rad):g} deg; margins {', '.join(config.margins)}; "
             f"P(safe) noise {config.hda.noise}." + _algorithms(config))
    terr_lines = [f"- **{t}**: {sc.description}" for t, sc in scenarios.items()]
    diffs = difference_sentences(summary)
    few = too_few_runs(summary)
    if not diffs and few is None:
        diffs = ["Every value of the thesis's Tables 3.2-3.4 lies within our 95 % interval."]
    if few is not None:
        diffs = [few] + diffs
    md = ["# lunarhda Monte Carlo report", "", intro, "", "Terrains:", *terr_lines, "",
          "## Findings", "", *[f"- {f}" for f in finds], "",
          f"## Differences from the thesis ({EXCLUDED_MARK} in the tables)", "", *[f"- {d}" for d in diffs], ""]
    for t in tables:
        md += [_md_table(*t), ""]
    md += ["## Figures", ""] + [f"![{f}]({f})" for f in figs] + [""]
    from .io import write_text

    for name, text in (("report.md", "\n".join(md)), ("report.html", _html(intro, terr_lines, finds, diffs, tables, figs))):
        write_text(os.path.join(out_dir, name), text)


def _algorithms(config) -> str:
    """The introduction's sentence on which rows are the thesis's algorithm and which ours."""
    if getattr(config, "thesis", False):
        return (" The strategies under their own names (Tables 3.2-3.4) are the thesis's algorithm: margin none, "
                "no P(safe) and no P(safe) guard (the maps and designations of --margins none --noise none). "
                "The rows labelled ours are our algorithm on the same measurements (margins "
                f"{', '.join(config.margins)}, P(safe) noise {config.hda.noise} and its guard, the psafe strategy), "
                "in a table of their own.")
    return (" Every row is our algorithm as configured (not the thesis's unless margin none with noise none); "
            "lunarhda montecarlo --all without --margins, --noise or --min-psafe runs the thesis's beside it.")


def _html(intro, terr_lines, finds, diffs, tables, figs) -> str:
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
             "table{border-collapse:collapse;margin-bottom:1.5em}"
             "td,th{border:1px solid #999;padding:3px 8px;font-size:90%}th{background:#eee}")
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>lunarhda Monte Carlo report</title>"
             f"<style>{style}</style></head><body><h1>lunarhda Monte Carlo report</h1>",
             f"<p>{html.escape(intro)}</p><ul>"]
    parts += [f"<li>{html.escape(t[2:].replace('**', ''))}</li>" for t in terr_lines]
    parts.append("</ul><h2>Findings</h2><ul>")
    parts += [f"<li>{html.escape(f.replace('**', ''))}</li>" for f in finds]
    parts.append(f"</ul><h2>Differences from the thesis ({EXCLUDED_MARK} in the tables)</h2><ul>")
    parts += [f"<li>{html.escape(d)}</li>" for d in diffs]
    parts.append("</ul>")
    parts += [_html_table(*t) for t in tables]
    parts += ["<h2>Figures</h2>"] + [f"<img src='{f}' style='max-width:100%'>" for f in figs]
    parts.append("</body></html>\n")
    return "\n".join(parts)
