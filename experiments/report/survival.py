"""Does Ours transfer faster? Survival analysis of steps-to-threshold, with intervals and a computed verdict.

Input: compact runs (:mod:`experiments.report.runs`) of one table: per run its column, method, seed, source,
``time`` (env steps to the first success, or the censoring time: the steps it was observed for) and ``event``
(it succeeded). A run that did not succeed within its budget is *censored* ("not solved by ``time``"), not a
score of ``time``: the field's tool for such data is survival analysis, here with the field's libraries.

Per method × column (:class:`Arm`):

* successes with a Wilson 95 % interval (``statsmodels.stats.proportion.proportion_confint(method="wilson")``);
* the Kaplan–Meier fraction solved against env steps (``scipy.stats.ecdf`` on ``CensoredData``; fraction solved
  = 1 − the survival function), with a pointwise 95 % band (Greenwood's variance on the log(−log) scale,
  ``sf.confidence_interval(method="log-log")``: it stays inside [0, 1] and covers better than the linear band
  in small samples). The formula is undefined where the survival function is 1 or 0: before the first success
  the band is [0, 0]; once every run still at risk has solved, its upper end is 1 and its lower end is carried
  from the last step where it is defined (a conservative choice; the formula gives none). Read at the budget;
  and the median steps-to-threshold with its 95 % CI from the first steps where the curve and its band reach
  one half (None, "not reached", where one never does). This is the Brookmeyer–Crowley interval of
  ``statsmodels``' ``SurvfuncRight.quantile_ci(method="cloglog")`` (a test checks it), except that statsmodels
  closes an upper end at the last success where every run at risk solved and we say "not reached";
* the interquartile mean of steps (``scipy.stats.trim_mean(x, 0.25)``; a run that did not succeed counts at its
  budget, the paper's convention, so a diverged run does not look fast) with a percentile bootstrap 95 % CI
  resampled *within each source* (seed i uses source i mod K, so runs sharing a source are not independent;
  ``scipy.stats.bootstrap`` has no strata).

Ours (each method named ``ours*``: the curriculum methods of ``eieo_jax.methods``) against each baseline of the
same column (:class:`Comparison`):

* the log-rank test's two-sided p-value, stratified by source (``statsmodels.duration.survfunc.survdiff(...,
  strata=source)``) where the runs come from more than one source, ``scipy.stats.logrank`` where from one (the
  two agree on one stratum; a test checks it). A run without a source (Random) goes in the stratum its seed's
  source would be (seed mod K), so the paired seeds stay paired. No success in either arm: p = 1;
* P(Ours first): the probability that a random Ours run solves before a random baseline run, censoring handled
  pairwise (Gehan): a pair counts 1 when Ours' success comes before the baseline's time (or at the same time as
  its censoring: a success precedes a censoring at the same step, as in Kaplan–Meier), 0 the other way round,
  ½ when tied or undetermined (both censored, or one censored before the other's success). With a stratified
  bootstrap 95 % CI;
* Holm's correction over the baselines of the column for each Ours variant
  (``statsmodels.stats.multitest.multipletests(method="holm")``) and the verdict at ``alpha``: "Ours faster than
  B" / "B faster than Ours" when the adjusted p-value is below ``alpha``, the direction from P(Ours first), and
  "no difference shown" otherwise (or "curves differ, neither first" in the rare case of a rejection with P(Ours
  first) exactly ½).

Per column, :func:`min_runs` says how many runs per method the test needs before *any* outcome could be
significant after Holm (with 3 seeds it often cannot), and :func:`runs_needed` how many would detect the
observed effect with 80 % power (a simulation resampling the observed runs). :class:`Claim` sets the paper's
claim for the column (from the table module's ``PAPER`` means) beside the verdicts.

Steps are env steps throughout (the markdown shows them ×1000). ``python -m experiments.verdicts RUNS [--out DIR]``
(``runs.jsonl.gz`` or ``results.jsonl``) prints the verdicts of a sweep's runs and writes the figure and JSON.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
import zlib
from pathlib import Path
from typing import Mapping, NamedTuple, Sequence

import numpy as np
from scipy import stats
from statsmodels.duration.survfunc import survdiff
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.proportion import proportion_confint

from experiments.report.scoring import LABELS, LETTERS
from experiments.report.runs import column_tag

ALPHA = 0.05
CONFIDENCE = 0.95
BAND_METHOD = "log-log"
N_BOOT = 2000
FASTER, SLOWER, NO_DIFFERENCE, CROSSING = "Ours faster than {b}", "{b} faster than Ours", "no difference shown", \
    "curves differ, neither first"


class Interval(NamedTuple):
    """A confidence interval; an end is None where it is not reached (a median upper end)."""

    low: float | None
    high: float | None


def is_ours(method: str) -> bool:
    """A curriculum method: the registry (``eieo_jax.methods``) names them ``ours*``."""
    return method.startswith("ours")


def wilson(successes: int, n: int, alpha: float = 1 - CONFIDENCE) -> Interval:
    """Wilson score interval of a success fraction (``proportion_confint(method="wilson")``)."""
    if n == 0:
        return Interval(None, None)
    low, high = proportion_confint(successes, n, alpha=alpha, method="wilson")
    return Interval(float(low), float(high))


# ---- Kaplan–Meier ------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class KMCurve:
    """Kaplan–Meier fraction solved against env steps, right-continuous: from ``times[k]`` on (up to the next)
    it is ``solved[k]`` (0 before ``times[0]``). ``times``: f64[T] the distinct times of the runs (successes
    and censorings), ascending; ``solved``, ``low``, ``high``: f64[T] the estimate and its pointwise band
    (module docstring); ``n`` runs; ``budget``: the largest budget among them."""

    times: np.ndarray
    solved: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: int
    budget: int

    def at(self, steps: float) -> tuple[float, Interval]:
        """The fraction solved by ``steps`` env steps and its band there."""
        k = int(np.searchsorted(self.times, steps, side="right")) - 1
        if k < 0:
            return 0.0, Interval(0.0, 0.0)
        return float(self.solved[k]), Interval(float(self.low[k]), float(self.high[k]))

    def median(self) -> tuple[float | None, Interval]:
        """Median steps-to-threshold (the first time the fraction solved reaches ½) and its CI: the first times
        the band's upper and lower ends reach ½ (None: not reached)."""
        return _first(self.times, self.solved), Interval(_first(self.times, self.high), _first(self.times, self.low))


def _first(times: np.ndarray, values: np.ndarray, level: float = 0.5) -> float | None:
    hit = np.nonzero(values >= level - 1e-12)[0]
    return float(times[hit[0]]) if hit.size else None


def kaplan_meier(runs: Sequence[dict], confidence: float = CONFIDENCE) -> KMCurve:
    """The Kaplan–Meier curve of ``runs`` (at least one): ``scipy.stats.ecdf`` of their censored times."""
    if not runs:
        raise ValueError("kaplan_meier: no runs")
    time, event = _times(runs)
    sf = stats.ecdf(stats.CensoredData(uncensored=time[event], right=time[~event])).sf
    with warnings.catch_warnings():  # undefined where sf is 0 or 1: filled below
        warnings.simplefilter("ignore", RuntimeWarning)
        band = sf.confidence_interval(confidence, method=BAND_METHOD)
    s, lo, hi = sf.probabilities, band.low.probabilities, band.high.probabilities
    lo = np.where(s >= 1, 1.0, np.where(s <= 0, 0.0, lo))
    hi = _carry(np.where(s >= 1, 1.0, hi))
    return KMCurve(times=np.asarray(sf.quantiles, float), solved=1 - s, low=1 - hi, high=1 - lo, n=len(runs),
                   budget=max(int(r["budget"]) for r in runs))


def _carry(x: np.ndarray) -> np.ndarray:
    """NaNs replaced by the last finite value before them (1 where there is none)."""
    ok = np.isfinite(x)
    last = np.maximum.accumulate(np.where(ok, np.arange(len(x)), -1))
    return np.where(last >= 0, x[np.maximum(last, 0)], 1.0)


def _times(runs: Sequence[dict]) -> tuple[np.ndarray, np.ndarray]:
    """``time``: f64[N] env steps, ``event``: bool[N]."""
    return (np.asarray([r["time"] for r in runs], float), np.asarray([bool(r["event"]) for r in runs], bool))


# ---- one method × column -----------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Arm:
    """One method × column (env steps; fractions in [0, 1]). ``solved``: the KM fraction solved at ``budget``;
    ``median``: KM median steps (None: not reached); ``iqm``: interquartile mean of steps, non-successes at the
    budget; ``strata``: sources among the runs."""

    method: str
    column: str
    n: int
    successes: int
    diverged: int
    wilson: Interval
    budget: int
    solved: float
    solved_ci: Interval
    median: float | None
    median_ci: Interval
    iqm: float
    iqm_ci: Interval
    strata: int


def arm(runs: Sequence[dict], seed: int = 0, n_boot: int = N_BOOT) -> Arm:
    """The :class:`Arm` of one method × column's runs (at least one)."""
    km = kaplan_meier(runs)
    solved, solved_ci = km.at(km.budget)
    median, median_ci = km.median()
    strata = _labels([r.get("source_index") for r in runs])
    iqm, iqm_ci = iqm_steps(runs, seed=seed, n_boot=n_boot)
    successes = sum(bool(r["event"]) for r in runs)
    return Arm(method=runs[0]["method"], column=str(runs[0]["column"]), n=len(runs), successes=successes,
               diverged=sum(bool(r.get("diverged")) for r in runs), wilson=wilson(successes, len(runs)),
               budget=km.budget, solved=solved, solved_ci=solved_ci, median=median, median_ci=median_ci, iqm=iqm,
               iqm_ci=iqm_ci, strata=len(set(strata.tolist())))


def _labels(values) -> np.ndarray:
    """Integer labels of hashable values (None its own label)."""
    codes = {v: i for i, v in enumerate(dict.fromkeys(values))}
    return np.asarray([codes[v] for v in values], int)


def resample(rng: np.random.Generator, strata: np.ndarray, n_boot: int) -> np.ndarray:
    """i[n_boot, N] bootstrap indices into N items, each stratum resampled with replacement within itself (its
    size kept). Where every stratum holds one item (one seed per source) a stratified bootstrap has no spread, so
    the items are resampled as one stratum (the interval then ignores the sources; say so where it matters)."""
    strata = np.asarray(strata)
    if len(np.unique(strata)) == len(strata):
        strata = np.zeros(len(strata), int)
    out = np.empty((n_boot, len(strata)), int)
    for s in np.unique(strata):
        members = np.flatnonzero(strata == s)
        out[:, members] = members[rng.integers(0, len(members), (n_boot, len(members)))]
    return out


def _percentile(values: np.ndarray, confidence: float = CONFIDENCE) -> Interval:
    q = (1 - confidence) / 2
    low, high = np.quantile(values, [q, 1 - q])
    return Interval(float(low), float(high))


def iqm_steps(runs: Sequence[dict], seed: int = 0, n_boot: int = N_BOOT) -> tuple[float, Interval]:
    """IQM of steps (non-successes at their budget) and its bootstrap CI stratified by source."""
    x = np.asarray([r["time"] if r["event"] else r["budget"] for r in runs], float)
    idx = resample(np.random.default_rng(seed), _labels([r.get("source_index") for r in runs]), n_boot)
    return float(stats.trim_mean(x, 0.25)), _percentile(stats.trim_mean(x[idx], 0.25, axis=1))


# ---- Ours against a baseline -------------------------------------------------------------------------------

def pair_strata(a: Sequence[dict], b: Sequence[dict]) -> np.ndarray:
    """i[len(a) + len(b)] the source stratum of each run of ``a`` then ``b``: its ``source_index``, or for a run
    without one (Random) its seed mod K (the source its seed would use; K sources among the runs)."""
    runs = list(a) + list(b)
    k = len({r["source_index"] for r in runs if r.get("source_index") is not None})
    return np.asarray([r["source_index"] if r.get("source_index") is not None else (r["seed"] % k if k else 0)
                       for r in runs], int)


def logrank(time: np.ndarray, event: np.ndarray, group: np.ndarray, strata: np.ndarray) -> float:
    """Two-sided log-rank p-value of two groups (``group``: bool[N], True the first): stratified
    (``survdiff(..., strata=)``) when ``strata`` has more than one value, ``scipy.stats.logrank`` otherwise; 1.0
    when there is no success to compare."""
    if not event.any():
        return 1.0
    if len(np.unique(strata)) > 1:
        try:
            _, p = survdiff(time, event.astype(int), group.astype(int), strata=strata)
        except np.linalg.LinAlgError:  # no information (every success in a stratum with one group)
            return 1.0
    else:
        a, b = (stats.CensoredData(uncensored=time[g & event], right=time[g & ~event]) for g in (group, ~group))
        with warnings.catch_warnings():  # 0/0 when no success has the two groups at risk: p is nan, read as 1
            warnings.simplefilter("ignore", RuntimeWarning)
            p = stats.logrank(a, b).pvalue
    return float(p) if np.isfinite(p) else 1.0


def first_matrix(a: Sequence[dict], b: Sequence[dict]) -> np.ndarray:
    """f64[len(a), len(b)]: per pair, 1 when ``a``'s run solved first, 0 when ``b``'s, ½ when tied or
    undetermined (module docstring)."""
    ta, ea = _times(a)
    tb, eb = _times(b)
    ta, ea, tb, eb = ta[:, None], ea[:, None], tb[None, :], eb[None, :]
    a_first = ea & ((ta < tb) | ((ta == tb) & ~eb))
    b_first = eb & ((tb < ta) | ((tb == ta) & ~ea))
    return np.where(a_first, 1.0, np.where(b_first, 0.0, 0.5))


def p_first(a: Sequence[dict], b: Sequence[dict], seed: int = 0, n_boot: int = N_BOOT) -> tuple[float, Interval]:
    """P(a random run of ``a`` solves before a random run of ``b``) and its bootstrap CI, each arm resampled
    within its sources."""
    w = first_matrix(a, b)
    rng = np.random.default_rng(seed)
    ia = resample(rng, _labels([r.get("source_index") for r in a]), n_boot)
    ib = resample(rng, _labels([r.get("source_index") for r in b]), n_boot)
    return float(w.mean()), _percentile(w[ia[:, :, None], ib[:, None, :]].mean(axis=(1, 2)))


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Ours variant ``ours`` against ``baseline`` in ``column``. ``p``: the log-rank p-value (``test`` names it;
    ``strata`` sources), ``p_holm``: Holm-adjusted over the column's baselines; ``p_first``: P(Ours first);
    ``runs_needed``: runs per method for 80 % power at the observed effect (None: more than ``max_n``, or not
    computed)."""

    column: str
    ours: str
    baseline: str
    n_ours: int
    n_base: int
    strata: int
    test: str
    p: float
    p_first: float
    p_first_ci: Interval
    p_holm: float | None = None
    verdict: str | None = None
    runs_needed: int | None = None
    power_max_n: int | None = None
    power_at_max: float | None = None


def compare(ours: Sequence[dict], base: Sequence[dict], seed: int = 0, n_boot: int = N_BOOT) -> Comparison:
    """Ours' runs against a baseline's runs of one column (no Holm, no verdict yet: :func:`analyse`)."""
    time, event = _times(list(ours) + list(base))
    group = np.arange(len(time)) < len(ours)
    strata = pair_strata(ours, base)
    k = len(np.unique(strata))
    pf, pf_ci = p_first(ours, base, seed=seed, n_boot=n_boot)
    return Comparison(column=str(ours[0]["column"]), ours=ours[0]["method"], baseline=base[0]["method"],
                      n_ours=len(ours), n_base=len(base), strata=k,
                      test=f"log-rank, stratified by source ({k} sources)" if k > 1 else "log-rank (one source)",
                      p=logrank(time, event, group, strata), p_first=pf, p_first_ci=pf_ci)


def verdict(p_adjusted: float, first: float, baseline: str, alpha: float = ALPHA) -> str:
    """The verdict of one comparison (module docstring): ``first`` is P(Ours first), ``baseline`` its label."""
    if not p_adjusted < alpha:
        return NO_DIFFERENCE
    if first == 0.5:
        return CROSSING
    return (FASTER if first > 0.5 else SLOWER).format(b=baseline)


def holm(comparisons: Sequence[Comparison], alpha: float = ALPHA) -> list[Comparison]:
    """The comparisons of one Ours variant in one column with Holm-adjusted p-values and verdicts."""
    if not comparisons:
        return []
    adjusted = multipletests([c.p for c in comparisons], alpha=alpha, method="holm")[1]
    label = lambda c: LABELS.get(c.baseline, c.baseline)  # noqa: E731
    return [dataclasses.replace(c, p_holm=float(q), verdict=verdict(q, c.p_first, label(c), alpha))
            for c, q in zip(comparisons, adjusted)]


# ---- how many runs ---------------------------------------------------------------------------------------

def _round_robin(n: int, k: int) -> np.ndarray:
    """i[n] the source of each of n seeds over k sources (seed i uses source i mod k)."""
    return np.arange(n) % max(k, 1)


def extreme_p(n: int, n_sources: int = 1) -> float:
    """The log-rank p-value of the most extreme outcomes of ``n`` runs per method (seeds spread over
    ``n_sources`` sources): every Ours run solves before any baseline run, which are censored after them; within
    each source the first m Ours runs tie at one step and the others solve one per step after (the smallest over
    m = 1 … n). With one source, an exhaustive search over every tie pattern finds no smaller p-value (a test
    checks n ≤ 6)."""
    src = _round_robin(n, n_sources)
    rank = np.arange(n) // max(n_sources, 1)  # a run's place among its source's runs
    strata, group = np.concatenate([src, src]), np.arange(2 * n) < n
    best = 1.0
    for m in range(1, n + 1):
        ours_time = np.maximum(rank - m + 2, 1).astype(float)
        best = min(best, logrank(np.concatenate([ours_time, np.full(n, n + 1.0)]), group, group, strata))
    return best


def min_runs(alpha: float = ALPHA, n_sources: int = 1, n_tests: int = 1, max_n: int = 200) -> int | None:
    """Fewest runs per method at which the most extreme outcome is significant after Holm over ``n_tests``
    baselines (its smallest p-value is multiplied by ``n_tests``); None when more than ``max_n``."""
    for n in range(2, max_n + 1):
        if extreme_p(n, n_sources) * n_tests < alpha:
            return n
    return None


CHECK_EVERY, SURE = 20, 0.99


class Power(NamedTuple):
    """Fewest runs per method (``n``; None: more than ``max_n``) at which the log-rank test rejects at ``alpha``
    in at least ``power`` of the simulations; ``power_at_max``: the estimate at ``max_n``."""

    n: int | None
    power: float
    alpha: float
    max_n: int
    power_at_max: float


def runs_needed(ours: Sequence[dict], base: Sequence[dict], alpha: float = ALPHA, power: float = 0.8,
                max_n: int = 64, sims: int = 200, seed: int = 0) -> Power:
    """Runs per method for ``power`` at ``alpha`` by simulation: draw n runs per method with replacement from the
    observed ones (seed i from source i mod K, resampled among that source's runs; a method without sources from
    all its runs), run the same test; the smallest such n, by bisection (power grows with n). Each n's
    simulations (``sims`` at most, seeded by ``seed`` and n) stop once their verdict is certain or the rejection
    rate's 99 % Wilson interval, checked every :data:`CHECK_EVERY`, lies above or below ``power``."""
    strata = pair_strata(ours, base)
    k = len(np.unique(strata))
    arms = [(_times(ours), strata[:len(ours)]), (_times(base), strata[len(ours):])]

    def reaches(n: int) -> tuple[bool, float]:
        rng = np.random.default_rng([seed, n])
        want = _round_robin(n, k)
        draws = [_draw(rng, arm_strata, want, sims) for _, arm_strata in arms]
        group, s = np.arange(2 * n) < n, np.concatenate([want, want])
        need, hits = math.ceil(power * sims), 0
        for i in range(sims):
            time = np.concatenate([t[d[i]] for ((t, _), _), d in zip(arms, draws)])
            event = np.concatenate([e[d[i]] for ((_, e), _), d in zip(arms, draws)])
            hits += logrank(time, event, group, s) < alpha
            if hits >= need or hits + sims - i - 1 < need:
                return hits >= need, hits / (i + 1)
            if (i + 1) % CHECK_EVERY == 0:  # the rate is clearly above or below the target: stop early
                low, high = wilson(hits, i + 1, alpha=1 - SURE)
                if low > power or high < power:
                    return low > power, hits / (i + 1)
        return hits >= need, hits / sims

    lowest = min_runs(alpha, k, max_n=max_n)
    if lowest is None or not (np.concatenate([e for (_, e), _ in arms])).any():
        return Power(None, power, alpha, max_n, 0.0)
    ok, at_max = reaches(max_n)
    if not ok:
        return Power(None, power, alpha, max_n, at_max)
    lo, hi = lowest, max_n  # reaches(hi) holds
    while lo < hi:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if reaches(mid)[0] else (mid + 1, hi)
    return Power(hi, power, alpha, max_n, at_max)


def _draw(rng: np.random.Generator, arm_strata: np.ndarray, want: np.ndarray, sims: int) -> np.ndarray:
    """i[sims, n] indices into one arm's runs: for seed j one of the runs of source ``want[j]`` (of all its runs
    where it has none from that source)."""
    out = np.empty((sims, len(want)), int)
    for s in np.unique(want):
        cols = np.flatnonzero(want == s)
        pool = np.flatnonzero(arm_strata == s)
        pool = pool if pool.size else np.arange(len(arm_strata))
        out[:, cols] = pool[rng.integers(0, len(pool), (sims, len(cols)))]
    return out


# ---- the paper's claim -----------------------------------------------------------------------------------

def paper_means(paper: Mapping, tag=column_tag) -> dict:
    """A table module's ``PAPER`` (``{method: {column: (mean, std) | None}}``, thousands of steps; None: "> budget")
    as ``{column tag: {method: mean | None}}``."""
    out: dict = {}
    for method, by_col in paper.items():
        for col, value in by_col.items():
            out.setdefault(tag(col), {})[method] = None if value is None else float(value[0])
    return out


def paper_direction(means: Mapping, ours: str, baseline: str) -> str | None:
    """The paper's ordering of ``ours`` and ``baseline`` in one column (``{method: mean | None}``): "faster",
    "slower" (Ours slower) or "neither" (both > budget or equal); None when the paper has either missing."""
    if ours not in means or baseline not in means:
        return None
    a, b = (math.inf if means[m] is None else means[m] for m in (ours, baseline))
    return "faster" if a < b else "slower" if a > b else "neither"


@dataclasses.dataclass(frozen=True)
class Claim:
    """The paper's claim for one column and Ours variant beside the verdicts here. ``paper``: ``{baseline:
    "faster" | "slower" | "neither"}`` (Ours faster / slower than it in the paper's means); ``status``: "holds"
    (every "faster" shown here), "partly holds", "not shown", "contradicted" (a baseline shown faster than Ours
    here that is not faster in the paper), or "no claim" (the paper has Ours faster than none); ``text``: one
    line."""

    column: str
    ours: str
    paper: dict
    status: str
    text: str


def claim(comparisons: Sequence[Comparison], means: Mapping, significant: str = "") -> Claim | None:
    """The :class:`Claim` of one Ours variant's comparisons in one column; ``means``: the paper's ``{method:
    mean | None}`` of the column; ``significant``: the paper's letters on Ours there (``scoring.LETTERS``),
    marked with * in the text. None when the paper has no number for this Ours variant."""
    if not comparisons or comparisons[0].ours not in means:
        return None
    ours, column = comparisons[0].ours, comparisons[0].column
    paper = {c.baseline: d for c in comparisons if (d := paper_direction(means, ours, c.baseline)) is not None}
    by = {c.baseline: c for c in comparisons}
    label = lambda b: LABELS.get(b, b) + ("*" if LETTERS.get(b, "?") in significant else "")  # noqa: E731
    claimed = [b for b, d in paper.items() if d == "faster"]
    shown = [b for b in claimed if by[b].verdict and by[b].verdict.startswith("Ours faster")]
    against = [b for b, d in paper.items() if d != "slower" and by[b].verdict and by[b].verdict.endswith("than Ours")]
    status = ("no claim" if not claimed else "contradicted" if against else "holds" if len(shown) == len(claimed)
              else "partly holds" if shown else "not shown")
    ptxt = lambda bs: ", ".join(f"{label(b)} (p_Holm {_p(by[b].p_holm)})" for b in bs) or "–"  # noqa: E731
    text = (f"{column}, {LABELS.get(ours, ours)}: paper: Ours faster than {', '.join(map(label, claimed)) or '–'}; "
            f"here shown for {ptxt(shown)}; not shown for {ptxt([b for b in claimed if b not in shown])}"
            + (f"; baseline faster here: {ptxt(against)}" if against else "") + f" → **{status}**")
    return Claim(column=column, ours=ours, paper=paper, status=status, text=text)


# ---- the whole table ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ColumnAnalysis:
    """One column: its arms by method, Ours' comparisons (Holm over the baselines per Ours variant), the paper's
    claims, the runs per method (``n``: the smallest arm) and :func:`min_runs` for its baselines."""

    column: str
    arms: dict
    comparisons: list
    claims: list
    n: int
    min_runs: int | None
    n_baselines: int


@dataclasses.dataclass(frozen=True)
class TableAnalysis:
    """The analysis of one table (:func:`analyse`); :meth:`to_json` for ``summary.json``, :func:`markdown`."""

    table: str | None
    alpha: float
    columns: list

    def to_json(self) -> dict:
        return _jsonable(self)

    def markdown(self, column_label=str) -> str:
        return markdown(self, column_label)

    def verdict_lines(self, column_label=str) -> list[str]:
        return verdict_lines(self, column_label)


def _jsonable(x):
    if dataclasses.is_dataclass(x):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, tuple) and hasattr(x, "_asdict"):
        return {k: _jsonable(v) for k, v in x._asdict().items()}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def order(methods) -> list[str]:
    """Methods in the tables' order (:data:`scoring.LABELS`: Ours variants, then the baselines), others after."""
    rank = {m: i for i, m in enumerate(LABELS)}
    return sorted(dict.fromkeys(methods), key=lambda m: (rank.get(m, len(rank)), m))


def _column_key(tag: str):
    try:
        return (0, float(tag), tag)
    except ValueError:
        return (1, 0.0, tag)


def analyse(runs: Sequence[dict], paper: Mapping | None = None, paper_letters: Mapping | None = None,
            alpha: float = ALPHA, columns: Sequence[str] | None = None, seed: int = 0, n_boot: int = N_BOOT,
            power: bool = True, max_n: int = 64, sims: int = 200) -> TableAnalysis:
    """The survival analysis of one table's compact runs (module docstring). ``paper``/``paper_letters``: the
    table module's ``PAPER`` and ``PAPER_LETTERS`` (columns as the module writes them). ``power``: add
    :func:`runs_needed` at ``alpha`` / (the column's baselines), Bonferroni's bound on Holm's first step."""
    means = paper_means(paper) if paper else {}
    letters = {(m, column_tag(c)): v for (m, c), v in (paper_letters or {}).items()}
    columns = list(columns) if columns else sorted({str(r["column"]) for r in runs}, key=_column_key)
    out = []
    for col in columns:
        in_col = [r for r in runs if str(r["column"]) == col]
        by = {m: [r for r in in_col if r["method"] == m] for m in order(r["method"] for r in in_col)}
        base = [m for m in by if not is_ours(m)]
        arms = {m: arm(rs, seed=_seed(seed, col, m), n_boot=n_boot) for m, rs in by.items()}
        comparisons, claims = [], []
        for o in [m for m in by if is_ours(m)]:
            cs = holm([compare(by[o], by[b], seed=_seed(seed, col, o, b), n_boot=n_boot) for b in base], alpha)
            if power:
                cs = [_with_power(c, by[o], by[c.baseline], alpha / len(base), max_n, sims, seed) for c in cs]
            comparisons += cs
            cl = claim(cs, means.get(col, {}), letters.get((o, col), ""))
            claims += [cl] if cl else []
        k = len(np.unique(pair_strata(in_col, [])))
        out.append(ColumnAnalysis(column=col, arms=arms, comparisons=comparisons, claims=claims,
                                  n=min(len(rs) for rs in by.values()), n_baselines=len(base),
                                  min_runs=min_runs(alpha, k, len(base)) if base else None))
    table = next((r.get("table") for r in runs if r.get("table")), None)
    return TableAnalysis(table=table, alpha=alpha, columns=out)


def _with_power(c: Comparison, ours, base, alpha, max_n, sims, seed) -> Comparison:
    p = runs_needed(ours, base, alpha=alpha, max_n=max_n, sims=sims, seed=seed)
    return dataclasses.replace(c, runs_needed=p.n, power_max_n=max_n, power_at_max=p.power_at_max)


def _seed(seed: int, *names) -> list[int]:
    """A bootstrap seed per cell, stable across processes (``hash`` of a str is not)."""
    return [seed, zlib.crc32("/".join(map(str, names)).encode())]


# ---- text -----------------------------------------------------------------------------------------------

def _k(steps) -> str:
    return "–" if steps is None else f"{steps / 1000:.1f}"


def _ci(iv: Interval, fmt) -> str:
    return f"[{fmt(iv.low)}, {fmt(iv.high)}]"


def _frac(x) -> str:
    return "–" if x is None else f"{x:.2f}"


def _p(x) -> str:
    return "–" if x is None else f"{x:.2g}" if x < 0.01 else f"{x:.2f}"


HEADER = "Verdict (log-rank, stratified by source; Holm over the column's baselines, α = {alpha:g})"


def markdown(analysis: TableAnalysis, column_label=str) -> str:
    """Per column and Ours variant a verdict table (steps ×1000; intervals 95 %), the paper's claim under it."""
    lines = []
    for col in analysis.columns:
        lines += [f"### {column_label(col.column)} — " + HEADER.format(alpha=analysis.alpha), "",
                  _can_show(col, analysis.alpha), ""]
        for ours in [m for m in col.arms if is_ours(m)] or [None]:
            lines += _verdict_table(col, ours) + [""]
        lines += [f"- {c.text}" for c in col.claims] + ([""] if col.claims else [])
    lines.append("Successes: Wilson 95 % interval. KM: Kaplan–Meier fraction solved by the budget, runs that stopped "
                 "or diverged censored at the steps they ran (band: Greenwood, log(−log)). Median: KM median "
                 "steps ×1000 (– : not reached). IQM: interquartile mean of steps ×1000, non-successes at the "
                 "budget, bootstrap CI resampled within sources. P(Ours first): a random Ours run solves before a "
                 "random baseline run (pairs undetermined by censoring count ½). Runs for 80 % power: "
                 "simulated from the observed runs at α / (baselines).")
    return "\n".join(lines) + "\n"


def _verdict_table(col: ColumnAnalysis, ours: str | None) -> list[str]:
    head = ("| method | successes [Wilson] | KM solved by budget | median | IQM | p (raw / Holm) | P(Ours first) | "
            "verdict | runs for 80 % power |")
    rows = [head, "|" + "---|" * 9]
    by = {c.baseline: c for c in col.comparisons if c.ours == ours}
    for m, a in col.arms.items():
        if is_ours(m) and m != ours:
            continue
        c = by.get(m)
        cells = [LABELS.get(m, m),
                 f"{a.successes}/{a.n} {_ci(a.wilson, _frac)}" + (f", {a.diverged} diverged" if a.diverged else ""),
                 f"{a.solved:.2f} {_ci(a.solved_ci, _frac)}", f"{_k(a.median)} {_ci(a.median_ci, _k)}",
                 f"{_k(a.iqm)} {_ci(a.iqm_ci, _k)}"]
        if c is None:
            cells += ["", "", "", ""]
        else:
            need = f"{c.runs_needed}" if c.runs_needed else f"> {c.power_max_n}" if c.power_max_n else ""
            cells += [f"{_p(c.p)} / {_p(c.p_holm)}", f"{c.p_first:.2f} {_ci(c.p_first_ci, _frac)}", c.verdict or "",
                      need]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def _can_show(col: ColumnAnalysis, alpha: float) -> str:
    if not col.n_baselines:
        return "No baseline in this column."
    if col.min_runs is None or col.n < col.min_runs:
        need = f"at least {col.min_runs}" if col.min_runs else "more"
        return (f"{col.n} seeds: no difference can be shown (the log-rank test needs {need} runs per method "
                f"before even the most extreme outcome is significant at α = {alpha:g} after Holm over "
                f"{col.n_baselines} baselines).")
    return f"{col.n} runs per method (at least {col.min_runs} needed before any difference can be shown)."


def verdict_lines(analysis: TableAnalysis, column_label=str) -> list[str]:
    """Short lines for a sweep's console: per column whether a difference can be shown, the verdicts that
    found one and the paper's claims."""
    lines = []
    for col in analysis.columns:
        head = f"{column_label(col.column)}: "
        if col.n_baselines and (col.min_runs is None or col.n < col.min_runs):
            lines.append(head + f"{col.n} seeds: no difference can be shown")
            continue
        found = [f"{_verdict_text(c)} (p_Holm {_p(c.p_holm)})" for c in col.comparisons
                 if c.verdict and c.verdict != NO_DIFFERENCE]
        lines.append(head + ("; ".join(found) if found else NO_DIFFERENCE + " against any baseline"))
        lines += [f"  {c.text}" for c in col.claims]
    return lines


def _verdict_text(c: Comparison) -> str:
    """The verdict naming the Ours variant (plain "Ours" for ``ours``)."""
    return c.verdict if c.ours == "ours" else c.verdict.replace("Ours", LABELS.get(c.ours, c.ours))


# ---- the figure -----------------------------------------------------------------------------------------

def plot_survival(runs: Sequence[dict], path: str | Path, title: str = "", columns: Sequence[str] | None = None,
                  column_label=str, per_row: int = 4) -> Path:
    """One panel per column, one line per method: the Kaplan–Meier fraction solved against env steps (a step
    function) with its 95 % band, to the budget. PNG (matplotlib Agg) at ``path``."""
    from experiments.report import plots  # sets the Agg backend
    import matplotlib.pyplot as plt

    columns = list(columns) if columns else sorted({str(r["column"]) for r in runs}, key=_column_key)
    n_rows, n_cols = -(-len(columns) // per_row), min(len(columns), per_row)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(4.2 * n_cols, 3.4 * n_rows), squeeze=False, sharey=True)
    for ax in axes.flat[len(columns):]:
        ax.axis("off")
    for ax, col in zip(axes.flat, columns):
        rs = [r for r in runs if str(r["column"]) == col]
        for m in order(r["method"] for r in rs):
            km = kaplan_meier([r for r in rs if r["method"] == m])
            x = np.concatenate([[0.0], km.times, [km.budget]]) / 1000
            pad = lambda v: np.concatenate([[0.0], v, v[-1:]])  # noqa: E731
            color = plots.COLORS.get(m)
            ax.step(x, pad(km.solved), where="post", color=color, lw=1.3, label=f"{LABELS.get(m, m)} (n={km.n})")
            ax.fill_between(x, pad(km.low), pad(km.high), step="post", color=color, alpha=0.12, lw=0)
        budget = max(r["budget"] for r in rs)
        ax.axvline(budget / 1000, color="k", ls=":", lw=0.8)
        ax.set_xlim(0, budget / 1000 * 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(column_label(col))
        ax.set_xlabel("env steps (×1000)")
        ax.legend(fontsize=7, loc="best")
    for row in axes:
        row[0].set_ylabel("fraction solved (Kaplan–Meier, 95 % band)")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ---- the command line -------------------------------------------------------------------------------------
