"""Issue 27: the thesis's Tables 3.2-3.4 by default, our additions beside them.

Pinned to things outside the code under test: the thesis's algorithm rows equal a campaign
run explicitly with ``--margins none --noise none``; the Wilson interval equals scipy's and
the score formula worked by hand; a report sentence appears exactly for the cells whose
interval excludes the thesis's value (Tables 3.3-3.4 of the thesis, p. 37).
"""
import json
import math

import numpy as np
import pytest
from scipy.stats import binomtest, bootstrap

from lunarhda.cli import _montecarlo_algorithm, build_parser
from lunarhda.hazards import STRATEGIES, THESIS_STRATEGIES
from lunarhda.montecarlo import (CampaignConfig, TerrainSpec, bootstrap_mean, load_runs, run_one,
                                 summarise, wilson_interval)
from lunarhda.pipeline import HdaConfig
from lunarhda import report
from lunarhda.report import EXCLUDED_MARK, difference_sentences, thesis_cells
from lunarhda.scenarios import THESIS_TABLE_3_3
from test_contract import _run, check


def _algorithm(*opts):
    a = build_parser().parse_args(["montecarlo", "--out", "x", *opts])
    specs = (tuple(TerrainSpec(n) for n in ("steep", "rough", "lunar-steep", "lunar-rough", "lunar-smooth"))
             if a.all else tuple(TerrainSpec(n) for n in a.terrain))
    return _montecarlo_algorithm(a, specs)


# --------------------------------------------------------------------------- the default and overrides

def test_all_runs_the_thesis_algorithm_beside_ours_by_default():
    thesis, margins, noise, min_psafe, strategies = _algorithm("--all")
    assert thesis and margins == ("auto",) and noise == "auto" and min_psafe == "auto"
    assert strategies == tuple(STRATEGIES)
    # a thesis terrain named alone is the thesis's campaign too; the other terrains are not
    assert _algorithm("--terrain", "lunar-smooth")[0]
    assert not _algorithm("--terrain", "rock-carpet")[0]
    assert not _algorithm("--terrain", "lunar-smooth", "--terrain", "rolling")[0]
    cfg = CampaignConfig((TerrainSpec("steep"),), runs=1, thesis=True, margins=("auto",))
    assert cfg.thesis_strategies == THESIS_STRATEGIES
    assert cfg.row_keys()[:4] == [("thesis", "none", s) for s in THESIS_STRATEGIES]
    assert cfg.row_keys()[4:] == [("ours", "auto", s) for s in STRATEGIES]


@pytest.mark.parametrize("opts, want", [
    (("--margins", "auto"), (False, ("auto",), "auto", "auto")),
    (("--margins", "none"), (False, ("none",), "auto", "auto")),
    (("--min-psafe", "none"), (False, ("auto",), "auto", "none")),
    (("--noise", "none"), (False, ("auto",), "none", "auto")),
    (("--margins", "none", "--noise", "none"), (False, ("none",), "none", "auto")),
])
def test_an_explicit_option_wins_over_the_default(opts, want):
    thesis, margins, noise, min_psafe, strategies = _algorithm("--all", *opts)
    assert (thesis, margins, noise, min_psafe) == want
    # without P(safe) the psafe strategy cannot run: the default strategies drop it
    assert strategies == (THESIS_STRATEGIES if noise == "none" else tuple(STRATEGIES))


def test_noise_none_with_an_explicit_psafe_strategy_is_a_bad_option(tmp_path):
    check(["montecarlo", "--all", "--noise", "none", "--strategies", "ls,psafe", "--out", tmp_path / "o"],
          2, "--noise none: strategy 'psafe' needs P(safe)", work=tmp_path)
    check(["montecarlo", "--all", "--noise", "none", "--min-psafe", "0.9", "--out", tmp_path / "o"],
          2, "--min-psafe needs P(safe)", work=tmp_path)


def test_thesis_rows_are_the_explicit_margin_none_noise_none_campaign():
    """The thesis's algorithm on our measurement = a campaign with those options (same seeds)."""
    both = CampaignConfig((TerrainSpec("lunar-smooth"),), runs=2, seed=3, thesis=True)
    plain = CampaignConfig((TerrainSpec("lunar-smooth"),), runs=2, seed=3, strategies=THESIS_STRATEGIES,
                           margins=("none",), hda=HdaConfig(noise="none", min_psafe=None))
    for run in range(2):
        a = [r for r in run_one(both, 0, run) if r["algorithm"] == "thesis"]
        b = run_one(plain, 0, run)
        assert [r["strategy"] for r in a] == list(THESIS_STRATEGIES) == [r["strategy"] for r in b]
        for x, y in zip(a, b):
            for k in x:
                if k.startswith("t_") or k == "algorithm":
                    continue
                u, v = x[k], y[k]
                assert u == v or (isinstance(u, float) and math.isnan(u) and math.isnan(v)), (run, k, u, v)
            assert math.isnan(x["p_safe"])           # no P(safe) in the thesis's algorithm


# --------------------------------------------------------------------------- intervals

def test_wilson_interval_is_scipys_and_the_hand_formula():
    # k = 21 of n = 50, z = 1.959964: p = 0.42, z^2 = 3.841459
    # centre (0.42 + 3.841459 / 100) / (1 + 3.841459 / 50) = 0.458415 / 1.076829 = 0.425708
    # half z sqrt(0.42 * 0.58 / 50 + 3.841459 / 10000) / 1.076829 = 1.959964 * 0.072499 / 1.076829 = 0.131958
    lo, hi = wilson_interval(21, 50)
    assert lo == pytest.approx(0.293750, abs=2e-6) and hi == pytest.approx(0.557666, abs=2e-6)
    for k, n in [(21, 50), (0, 50), (50, 50), (13, 50), (1, 3)]:
        ci = binomtest(k, n).proportion_ci(method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_bootstrap_mean_is_scipys_percentile_bootstrap_with_the_seeded_generator():
    d = np.random.default_rng(5).normal(0.07, 0.01, 50)
    lo, hi = bootstrap_mean(d, 11)
    ref = bootstrap((d,), np.mean, n_resamples=2000, method="percentile", vectorized=True,
                    rng=np.random.default_rng(11)).confidence_interval
    assert (lo, hi) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert lo < d.mean() < hi
    assert bootstrap_mean(np.full(7, 0.2), 0) == pytest.approx((0.2, 0.2))


# --------------------------------------------------------------------------- sentences

def _entry(k, n, d, algorithm="thesis"):
    d = np.asarray(d, float)
    return {"n": n, "n_no_safe_site": 0, "safe_probability": k / n,
            "safe_probability_ci95": list(wilson_interval(k, n)), "rmse_m": float(np.sqrt(np.mean(d ** 2))),
            "rmse_m_ci95": [float(d.min()), float(d.max())], "algorithm": algorithm,
            "mean_roughness_m": 0.07, "mean_roughness_m_ci95": [0.041, 0.09],
            "mean_slope_deg": 8.0, "mean_slope_deg_ci95": [7.9, 8.1]}


def test_an_excluded_cell_gets_its_sentence_and_an_included_one_does_not(monkeypatch):
    # LS on lunar-smooth: 13 of 50 in the zone, Wilson [15.9, 39.6] %: the thesis's 42 % lies above
    # (42 - 0.5 > 39.6). LS+DTNR: 50 of 50, [92.9, 100]: the thesis's 100 lies inside.
    summary = {"lunar-smooth": {"ls": _entry(13, 50, [30.0, 34.0]), "ls+dtnr": _entry(50, 50, [14.0, 16.0])}}
    assert THESIS_TABLE_3_3["lunar-smooth"][:2] == (42, 100)
    cells = {(c["table"], c["column"]): c for c in thesis_cells(summary)}
    assert cells[("3.3", "ls")]["excluded"] and not cells[("3.3", "ls+dtnr")]["excluded"]
    assert not cells[("3.4", "ls")]["excluded"] and not cells[("3.4", "ls+dtnr")]["excluded"]   # 32.1, 15.4
    # the thesis's 0.02 m roughness is excluded, 8.5 deg slope too; 0.04 would not be (0.045 > 0.041)
    assert cells[("3.2", "roughness")]["excluded"] and cells[("3.2", "slope")]["excluded"]
    monkeypatch.setitem(report.CAUSES, ("3.3", "lunar-smooth", "ls"), "CAUSE-LS.")
    monkeypatch.setitem(report.CAUSES, ("3.3", "lunar-smooth", "ls+dtnr"), "CAUSE-DTNR.")
    text = difference_sentences(summary)
    assert len(text) == 3                     # 3.3 LS, 3.2 roughness, 3.2 slope
    ls = [t for t in text if "Table 3.3" in t]
    assert ls == ["Table 3.3 (safe-landing probability), LS on lunar-smooth: ours 26 % [16–40] over 50 runs, "
                  "the thesis 42 %, above our 95 % Wilson interval. Cause, found by experiment with 50 runs "
                  "per terrain, seed 0 (docs/montecarlo/experiments.py): CAUSE-LS."]
    assert not any("CAUSE-DTNR" in t or "LS+DTNR" in t for t in text)
    # when LS+DTNR drops to 41 of 50 ([69.2, 90.2] %) it is excluded and gets its cause
    summary["lunar-smooth"]["ls+dtnr"] = _entry(41, 50, [14.0, 16.0])
    assert any("LS+DTNR on lunar-smooth: ours 82 %" in t and t.endswith("CAUSE-DTNR.")
               for t in difference_sentences(summary))
    # the runs outside the zone that landed safely anyway are counted (from the runs, not the text)
    summary["lunar-smooth"]["ls"]["n_outside_true_safe"] = 30
    assert any("Of its 37 runs without a target in the zone, 30 landed on ground that is safe" in t
               for t in difference_sentences(summary))
    # a cause found for the thesis's algorithm is not printed under a row of ours
    summary["lunar-smooth"]["ls"]["algorithm"] = "ours"
    assert not any("CAUSE-LS" in t for t in difference_sentences(summary))


def test_too_few_runs_compare_nothing():
    """2 runs: a Wilson interval of 0 of 2 is [0, 66] % and a bootstrap of two values is them:
    no cell is excluded, and the report says why instead (``MIN_RUNS_COMPARE``)."""
    summary = {"lunar-smooth": {"ls": _entry(0, 2, [30.0, 30.0])}}
    cells = thesis_cells(summary)
    assert cells and not any(c["excluded"] or c["compared"] for c in cells)
    assert difference_sentences(summary) == []
    assert report.too_few_runs(summary).startswith("Not compared with the thesis: lunar-smooth (2 runs)")
    assert report.too_few_runs({"lunar-smooth": {"ls": _entry(13, 50, [30.0, 34.0])}}) is None
    # at the threshold the cell is compared again
    n = report.MIN_RUNS_COMPARE
    assert all(c["compared"] for c in thesis_cells({"lunar-smooth": {"ls": _entry(0, n, [30.0, 34.0])}}))


# --------------------------------------------------------------------------- end to end

def test_cli_campaign_end_to_end_with_the_thesis_rows_and_ours(tmp_path):
    out = tmp_path / "mc"
    rc, stdout, err = _run(["montecarlo", "--all", "--runs", "1", "--workers", "0", "--no-progress",
                            "--out", out])
    assert rc == 0, err
    rows = load_runs(str(out))
    assert len(rows) == 5 * (len(THESIS_STRATEGIES) + len(STRATEGIES))
    assert {(r["algorithm"], r["margin"]) for r in rows} == {("thesis", "none"), ("ours", "auto")}
    s = json.loads((out / "summary.json").read_text())
    assert s["campaign"]["thesis"] is True
    for t, by in s["terrains"].items():
        assert [k for k in by if not k.startswith("ours:")] == list(THESIS_STRATEGIES)
        assert all(by[k]["algorithm"] == "thesis" for k in THESIS_STRATEGIES)
        assert "ours:psafe+margin:auto" in by and by["ours:psafe+margin:auto"]["algorithm"] == "ours"
        assert len(by["ls"]["mean_roughness_m_ci95"]) == 2
    md = (out / "report.md").read_text()
    assert "## Differences from the thesis" in md and "Ours, not the thesis's algorithm" in md
    summary = summarise(rows, 0)
    excluded = [c for c in thesis_cells(summary) if c["excluded"]]
    sentences = difference_sentences(summary)
    assert len(sentences) == len(excluded)
    for line in sentences:
        assert f"- {line}" in md
    # each excluded cell is marked once in the tables; the mark is also explained in the heading and
    # in the titles of Tables 3.2, 3.3 and 3.4
    assert md.count(EXCLUDED_MARK) == len(excluded) + 4
    assert "ls+dtnr+dtns" in stdout and "ours:ls+margin:auto" in stdout
    # the thesis rows' parts are complete parts: a resume recomputes nothing
    rc, _, err = _run(["montecarlo", "--all", "--runs", "1", "--workers", "0", "--no-progress", "--resume",
                       "--out", out])
    assert rc == 0, err
    assert json.loads((out / "summary.json").read_text())["campaign"]["computed_this_call"] == 0


def test_cli_explicit_margins_auto_is_the_old_campaign(tmp_path):
    out = tmp_path / "mc"
    rc, _, err = _run(["montecarlo", "--terrain", "lunar-smooth", "--runs", "1", "--workers", "0",
                       "--no-progress", "--strategies", "ls,ls+dtnr", "--margins", "auto", "--out", out])
    assert rc == 0, err
    rows = load_runs(str(out))
    assert [(r["algorithm"], r["margin"], r["strategy"]) for r in rows] == [("ours", "auto", "ls"),
                                                                           ("ours", "auto", "ls+dtnr")]
    s = json.loads((out / "summary.json").read_text())
    assert list(s["terrains"]["lunar-smooth"]) == ["ls", "ls+dtnr"] and s["campaign"]["thesis"] is False
