"""The survival analysis against hand-computed and published cases, a null property test, power and the
verdict text (no JAX)."""

import itertools
import json
import warnings

import numpy as np
import pytest
from scipy import stats
from statsmodels.duration.survfunc import SurvfuncRight, survdiff
from statsmodels.stats.multitest import multipletests

from experiments.report import survival as sv


def _runs(method, times, events, column="1", budget=10, sources=None, start_seed=0):
    """Compact runs (the keys :func:`experiments.report.runs.compact` writes that the analysis reads)."""
    out = []
    for i, (t, e) in enumerate(zip(times, events)):
        seed = start_seed + i
        out.append({"run_id": f"t/{column}/{method}/s{seed}", "table": "t", "column": column, "method": method,
                    "seed": seed, "source_index": None if sources is None else sources[i], "budget": budget,
                    "time": float(t), "event": bool(e), "success": bool(e), "diverged": False})
    return out


# ---- Kaplan–Meier ------------------------------------------------------------------------------------------

def test_kaplan_meier_against_the_product_limit_by_hand():
    # successes at 2, 4, 4, 7; censored at 3, 6, 9 (7 runs)
    km = sv.kaplan_meier(_runs("m", [2, 3, 4, 4, 6, 7, 9], [1, 0, 1, 1, 0, 1, 0]))
    np.testing.assert_array_equal(km.times, [2, 3, 4, 6, 7, 9])
    # S(2) = 6/7; S(4) = 6/7 · 3/5 = 18/35 (5 at risk, 2 solve); S(7) = 18/35 · 1/2 = 9/35 (2 at risk)
    np.testing.assert_allclose(km.solved, [1 / 7, 1 / 7, 17 / 35, 17 / 35, 26 / 35, 26 / 35])
    # Greenwood at 4: Σ d / (n (n − d)) = 1/42 + 2/15; the log(−log) band S^exp(±1.96 √Σ / |log S|) is
    # [0.1178, 0.8132]
    solved, band = km.at(5)
    assert solved == pytest.approx(17 / 35)
    assert band.low == pytest.approx(1 - 0.81320, abs=2e-4) and band.high == pytest.approx(1 - 0.11776, abs=2e-4)
    assert km.at(1) == (0.0, sv.Interval(0.0, 0.0)) and km.at(10)[0] == pytest.approx(26 / 35)
    assert km.median()[0] == 7.0  # 17/35 < ½ at 4, 26/35 ≥ ½ at 7


def test_kaplan_meier_median_ci_matches_statsmodels_brookmeyer_crowley():
    rng = np.random.default_rng(3)
    t, c = np.round(rng.exponential(50, 12)) + 1, rng.exponential(120, 12)
    event = t <= c
    time = np.where(event, t, np.round(c) + 1)
    median, ci = sv.kaplan_meier(_runs("m", time, event, budget=400)).median()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = SurvfuncRight(time, event.astype(int))
        low, high = ref.quantile_ci(0.5, method="cloglog")
    assert (median, ci.low, ci.high) == (ref.quantile(0.5), low, high) == (20.0, 6.0, 111.0)


def test_kaplan_meier_edges_all_censored_and_all_solved():
    km = sv.kaplan_meier(_runs("m", [10, 10, 10], [0, 0, 0]))
    assert km.at(10) == (0.0, sv.Interval(0.0, 0.0)) and km.median() == (None, sv.Interval(None, None))
    km = sv.kaplan_meier(_runs("m", [1, 2, 3], [1, 1, 1]))
    solved, band = km.at(3)
    assert solved == 1.0 and band.high == 1.0 and 0 < band.low < 1  # the band stays defined where S = 0
    assert np.all(np.isfinite(km.low)) and np.all(km.low <= km.solved) and np.all(km.solved <= km.high)


def test_wilson_7_of_10():
    assert sv.wilson(7, 10) == pytest.approx((0.3968, 0.8922), abs=1e-4)


# ---- the log-rank test -------------------------------------------------------------------------------------

# scipy.stats.logrank's documented example (recurrent gliomas, weeks; its reference [2])
ASTROCYTOMA = ([6, 13, 21, 30, 37, 38, 49, 50, 63, 79, 86, 98, 202, 219], [31, 47, 80, 82, 82, 149])
GLIOBLASTOMA = ([10, 10, 12, 13, 14, 15, 16, 17, 18, 20, 24, 24, 25, 28, 30, 33, 35, 37, 40, 40, 46, 48, 76, 81,
                 82, 91, 112, 181], [34, 40, 70])


def _arrays(*samples):
    time = np.concatenate([np.r_[u, r] for u, r in samples]).astype(float)
    event = np.concatenate([np.r_[np.ones(len(u), bool), np.zeros(len(r), bool)] for u, r in samples])
    group = np.concatenate([np.full(len(u) + len(r), i == 0) for i, (u, r) in enumerate(samples)])
    return time, event, group


def test_logrank_published_case_and_survdiff_on_one_stratum():
    time, event, group = _arrays(ASTROCYTOMA, GLIOBLASTOMA)
    p = sv.logrank(time, event, group, np.zeros(len(time), int))
    assert p == pytest.approx(0.00618, abs=1e-5)  # the docs' p-value (statistic −2.73799)
    chisq, p_sm = survdiff(time, event.astype(int), group.astype(int), strata=np.zeros(len(time), int))
    assert p_sm == pytest.approx(p, rel=1e-9) and chisq == pytest.approx(2.73799 ** 2, rel=1e-5)


def test_stratified_logrank_of_a_duplicated_stratum_doubles_the_statistic():
    time, event, group = _arrays(ASTROCYTOMA, GLIOBLASTOMA)
    n = len(time)
    two = sv.logrank(np.r_[time, time], np.r_[event, event], np.r_[group, group], np.r_[np.zeros(n), np.ones(n)])
    assert two == pytest.approx(stats.chi2.sf(2 * 2.73799 ** 2, 1), rel=1e-4)


def test_logrank_without_successes_is_one():
    time, event = np.full(6, 10.0), np.zeros(6, bool)
    assert sv.logrank(time, event, np.arange(6) < 3, np.zeros(6, int)) == 1.0
    assert sv.logrank(time, event, np.arange(6) < 3, np.arange(6) % 2) == 1.0


def test_permuted_labels_give_uniform_p_values():
    rng = np.random.default_rng(7)
    n = 40
    time = np.minimum(rng.exponential(6.0, n), 10.0)
    event, strata = time < 10.0, np.arange(n) % 2
    ps = []
    for _ in range(200):
        group = np.zeros(n, bool)
        for s in (0, 1):  # half of each source to each method
            members = rng.permutation(np.flatnonzero(strata == s))
            group[members[: len(members) // 2]] = True
        ps.append(sv.logrank(time, event, group, strata))
    ps = np.asarray(ps)
    assert stats.kstest(ps, "uniform").pvalue > 0.01
    assert stats.binom(200, 0.05).ppf(0.001) <= np.sum(ps < 0.05) <= stats.binom(200, 0.05).ppf(0.999)


# ---- P(Ours first), Holm, verdicts ---------------------------------------------------------------------------

def test_probability_ours_first_pairwise_with_censoring():
    ours = _runs("ours", [2, 5, 10], [1, 1, 0])
    base = _runs("pnn", [3, 10], [1, 0])
    w = sv.first_matrix(ours, base)
    # 2 solves before 3 and before the censoring at 10; 5 comes after pnn's 3 but before its censoring at 10;
    # ours censored at 10: after pnn's 3 (0), and against pnn censored at 10: undetermined (½)
    np.testing.assert_array_equal(w, [[1, 1], [0, 1], [0, 0.5]])
    est, ci = sv.p_first(ours, base, n_boot=500)
    assert est == pytest.approx(3.5 / 6) and 0 <= ci.low <= est <= ci.high <= 1
    tie = sv.first_matrix(_runs("ours", [4, 4], [1, 1]), _runs("pnn", [4, 4], [1, 0]))
    np.testing.assert_array_equal(tie, [[0.5, 1], [0.5, 1]])  # a success precedes a censoring at the same step


def test_holm_and_verdicts():
    fast = _runs("ours", range(1, 11), [1] * 10, sources=[i % 2 for i in range(10)])
    slow = _runs("bss", [10] * 10, [0] * 10, sources=[i % 2 for i in range(10)])
    same = _runs("pnn", range(1, 11), [1] * 10, sources=[i % 2 for i in range(10)])
    cs = sv.holm([sv.compare(fast, slow), sv.compare(fast, same)])
    np.testing.assert_allclose([c.p_holm for c in cs], multipletests([c.p for c in cs], method="holm")[1])
    assert cs[0].strata == 2 and "stratified" in cs[0].test
    assert [c.verdict for c in cs] == ["Ours faster than BSS", "no difference shown"]
    assert sv.verdict(0.01, 0.2, "PNN") == "PNN faster than Ours"


def test_extreme_p_is_the_smallest_over_every_tie_pattern():
    for n in range(2, 7):
        best = 1.0
        for cuts in itertools.product((False, True), repeat=n - 1):  # Ours' steps: a new step after each cut
            ours = np.concatenate([[1.0], 1.0 + np.cumsum(cuts)])
            time, group = np.concatenate([ours, np.full(n, n + 1.0)]), np.arange(2 * n) < n
            best = min(best, sv.logrank(time, group, group, np.zeros(2 * n, int)))
        assert sv.extreme_p(n) == pytest.approx(best, rel=1e-12)


def test_three_seeds_cannot_show_a_difference():
    assert sv.extreme_p(2) > 0.05 > sv.extreme_p(3)  # one baseline, one source
    assert sv.min_runs(0.05, n_sources=1, n_tests=1) == 3
    assert sv.min_runs(0.05, n_sources=1, n_tests=5) == 4  # Holm over five baselines
    assert sv.min_runs(0.05, n_sources=3, n_tests=5) == 5
    runs = _runs("ours", [1, 2, 3], [1, 1, 1], budget=10) + [
        r for m in ("pnn", "l2sp", "bss", "finetune", "random") for r in _runs(m, [10] * 3, [0] * 3)]
    a = sv.analyse(runs, power=False, n_boot=200)
    assert a.columns[0].min_runs == 4
    assert a.verdict_lines() == ["1: 3 seeds: no difference can be shown"]
    assert "3 seeds: no difference can be shown" in a.markdown()
    assert all(c.verdict == "no difference shown" for c in a.columns[0].comparisons)


# ---- power ------------------------------------------------------------------------------------------------

def test_runs_needed_huge_effect_few_runs_no_effect_none():
    ours = _runs("ours", range(1, 6), [1] * 5, budget=100)
    base = _runs("pnn", [100] * 5, [0] * 5, budget=100)
    huge = sv.runs_needed(ours, base, alpha=0.05, max_n=32, sims=100)
    assert huge.n is not None and huge.n <= 4
    same = _runs("pnn", [5, 20, 60, 100, 100], [1, 1, 1, 0, 0], budget=100)
    none = sv.runs_needed(_runs("ours", [5, 20, 60, 100, 100], [1, 1, 1, 0, 0], budget=100), same, alpha=0.05,
                          max_n=32, sims=100)
    assert none.n is None and none.power_at_max < 0.8
    assert sv.runs_needed(_runs("ours", [100] * 3, [0] * 3, budget=100), base).n is None  # no success at all


# ---- the whole table --------------------------------------------------------------------------------------

def _table(seed=0, n=10):
    rng = np.random.default_rng(seed)
    runs = []
    for col, scale in (("LL-LR", {"ours": 20, "pnn": 60, "bss": 1e6, "random": 20}), ("LL-RL", None)):
        scale = scale or {"ours": 40, "pnn": 40, "bss": 1e6, "random": 40}
        for m, s in scale.items():
            t = rng.exponential(s, n)
            runs += _runs(m, np.minimum(np.round(t) + 1, 100), t < 99, column=col, budget=100,
                          sources=None if m == "random" else [i % 2 for i in range(n)])
    return runs


PAPER = {"ours": {("LL", "LR"): (10.0, 1.0), ("LL", "RL"): (10.0, 1.0)},
         "pnn": {("LL", "LR"): (50.0, 1.0), ("LL", "RL"): None},
         "bss": {("LL", "LR"): None, ("LL", "RL"): None},
         "random": {("LL", "LR"): (5.0, 1.0), ("LL", "RL"): None}}


def test_analyse_claims_json_and_markdown():
    a = sv.analyse(_table(), paper=PAPER, paper_letters={("ours", ("LL", "LR")): "b"}, n_boot=300, sims=60,
                   max_n=24)
    assert [c.column for c in a.columns] == ["LL-LR", "LL-RL"]
    first = a.columns[0]
    assert list(first.arms) == ["ours", "pnn", "bss", "random"]
    by = {c.baseline: c for c in first.comparisons}
    assert by["bss"].verdict == "Ours faster than BSS" and by["bss"].runs_needed is not None
    claim = first.claims[0]
    assert claim.paper == {"pnn": "faster", "bss": "faster", "random": "slower"}
    assert claim.status in ("holds", "partly holds") and "BSS*" in claim.text
    assert a.columns[1].claims[0].paper == {"pnn": "faster", "bss": "faster", "random": "faster"}
    js = a.to_json()
    assert js["columns"][0]["arms"]["ours"]["wilson"].keys() == {"low", "high"}
    json.dumps(js, allow_nan=False)
    md = a.markdown()
    assert "Verdict (log-rank, stratified by source; Holm over the column's baselines, α = 0.05)" in md
    assert "| method | successes [Wilson] | KM solved by budget | median | IQM | p (raw / Holm) | P(Ours first) |" in md
    assert sv.analyse(_table(), n_boot=300, power=False).to_json() == \
        sv.analyse(_table(), n_boot=300, power=False).to_json()  # seeded


def test_iqm_counts_failures_at_the_budget_and_resamples_within_sources():
    runs = _runs("m", [1, 2, 3, 4, 5, 6, 7, 8], [1, 1, 1, 1, 1, 1, 0, 0], budget=100, sources=[0, 1] * 4)
    est, ci = sv.iqm_steps(runs, n_boot=500)
    assert est == pytest.approx(stats.trim_mean([1, 2, 3, 4, 5, 6, 100, 100], 0.25))
    assert ci.low <= est <= ci.high
    idx = sv.resample(np.random.default_rng(0), np.array([0, 1] * 4), 50)
    assert np.all(idx % 2 == np.arange(8) % 2)  # each run's replacement comes from its own source


def test_plot_survival_writes_a_png(tmp_path):
    path = sv.plot_survival(_table(n=6), tmp_path / "survival.png", title="test")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert path.stat().st_size > 10_000


def test_command_line_writes_figure_and_json(tmp_path, capsys):
    from experiments.report import runs as runs_file

    from experiments import verdicts

    src = runs_file.write_runs(tmp_path / "runs.jsonl.gz", _table(n=4))
    verdicts.main([str(src), "--out", str(tmp_path / "out"), "--no-paper", "--no-power"])
    assert "Verdict (log-rank" in capsys.readouterr().out
    assert (tmp_path / "out" / "survival.png").exists()
    js = json.loads((tmp_path / "out" / "survival.json").read_text())
    assert js["table"] == "t" and js["verdict_lines"]
