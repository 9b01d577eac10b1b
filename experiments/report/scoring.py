"""The paper-style tables from per-run records: steps to threshold, mean ± std (×1000), Welch t-test letters.

Counting (DESIGN §4): a run's score is the env-step count of the first evaluation whose target return reaches the
success threshold — and, when the record names a ``target_class``, whose trajectory is in that homotopy class —
read from its kept per-update history, so any threshold can be applied afterwards. A run that never
reaches it within the budget, or that failed, counts as the budget. A cell reads ``> budget`` when more than half
of its runs did not succeed, and always shows the success count (e.g. ``4/5``). A letter marks a baseline that
Ours beats — lower mean and a two-sided Welch t-test at p < 0.05 (``scipy.stats.ttest_ind(equal_var=False)``).
The counting rule itself (:func:`steps_to_threshold`, :data:`MAJORITY`) lives below the pipeline, in
:mod:`experiments.pipeline.counting`, which also stamps records with it; both names are public here too.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Iterable, Mapping

import numpy as np
from scipy import stats

from eieo_jax.methods import METHODS
from experiments.pipeline.counting import MAJORITY, steps_to_threshold  # noqa: F401  (public here)

#: method -> its letter (``Method.letter``), in the paper's order (PNN, L²-SP, BSS, Fine-tune: ``METHODS``' order)
LETTERS = {n: m.letter for n, m in METHODS.items() if m.letter}
#: method -> its row label (``Method.label``), in the tables' order
LABELS = {n: m.label for n, m in METHODS.items()}
LATEX_LABELS = {**LABELS, "l2sp": r"L$^2$-SP"}


@dataclasses.dataclass
class Cell:
    """One method × column: scores in steps (budget for failures), success count."""

    scores: np.ndarray
    successes: int
    budget: int
    diverged: int = 0  # runs that met a non-finite loss (counted at the budget, shown in the text)

    @property
    def n(self) -> int:
        return len(self.scores)

    @property
    def over_budget(self) -> bool:
        return self.successes * 2 < self.n  # more than half did not succeed

    def text(self, letters: str = "") -> str:
        if self.n == 0:
            return "–"
        div = f", {self.diverged} diverged" if self.diverged else ""
        if self.over_budget:
            return f"> {_thousands(self.budget)} ({self.successes}/{self.n}{div})"
        mean, std = self.scores.mean() / 1000, self.scores.std(ddof=1) / 1000 if self.n > 1 else 0.0
        sup = f" ^{letters}" if letters else ""
        return f"{mean:.1f} ± {std:.1f}{sup} ({self.successes}/{self.n}{div})"


    def summary(self) -> dict:
        """JSON-able summary (steps in thousands; failures count as the budget)."""
        mean = float(self.scores.mean() / 1000) if self.n else None
        std = float(self.scores.std(ddof=1) / 1000) if self.n > 1 else None
        return {"n": self.n, "successes": self.successes, "diverged": self.diverged, "mean_k": mean, "std_k": std,
                "text": self.text()}


def _thousands(budget: int) -> str:
    """A budget in thousands of steps: ``300`` for 299 904 (whole updates), ``0.64`` for tiny test budgets."""
    k = budget / 1000
    return f"{k:.0f}" if k >= 10 else f"{k:g}"


def cell(records: Iterable[dict], threshold_of) -> Cell:
    """``threshold_of(record) -> float`` gives the success threshold of each record's task."""
    scores, successes, budget, diverged = [], 0, 0, 0
    for r in records:
        budget = r["budget"]
        s = None if r.get("failed") else steps_to_threshold(r["history"], threshold_of(r), r.get("target_class"))
        successes += s is not None
        diverged += bool(r.get("failed"))
        scores.append(budget if s is None else s)
    return Cell(np.asarray(scores, float), successes, budget, diverged)


def build_from_runs(runs: list[dict], methods: list[str], columns: list) -> dict:
    """:func:`build` from compact runs (:func:`experiments.report.runs.compact`: ``success``, ``time``, ``budget``,
    ``diverged``; a table joined from parts has no histories for the runs of earlier parts). The same cells as
    :func:`build` on the full records."""
    out = {}
    for col in columns:
        out[col] = {}
        for m in methods:
            rs = [r for r in runs if r["method"] == m and r["column"] == col]
            scores = [r["time"] if r["success"] else r["budget"] for r in rs]
            out[col][m] = Cell(np.asarray(scores, float), sum(bool(r["success"]) for r in rs),
                               max((r["budget"] for r in rs), default=0), sum(bool(r["diverged"]) for r in rs))
    return out


def beats(ours: Cell, other: Cell, alpha: float = 0.05) -> bool:
    """Ours has the lower mean and the two-sided Welch t-test rejects equal means at ``alpha``."""
    if ours.n < 2 or other.n < 2 or not ours.scores.mean() < other.scores.mean():
        return False
    if np.ptp(ours.scores) == 0 and np.ptp(other.scores) == 0:
        return True  # both constant and different: the difference is certain (the t statistic is infinite)
    with warnings.catch_warnings():  # near-constant samples: scipy warns about precision, the p-value stands
        warnings.simplefilter("ignore", RuntimeWarning)
        p = stats.ttest_ind(ours.scores, other.scores, equal_var=False).pvalue
    return bool(np.isfinite(p) and p < alpha)


def significance(cells: Mapping[str, Cell], ours: str = "ours") -> str:
    """Letters of the baselines that ``ours`` (any Ours variant) beats in one column."""
    if ours not in cells:
        return ""
    return "".join(LETTERS[m] for m in LETTERS if m in cells and beats(cells[ours], cells[m]))


def is_ours(method: str) -> bool:
    """A curriculum method (Ours and its variants), by the method registry (``Method.curriculum``)."""
    from eieo_jax.methods import METHODS

    return method in METHODS and METHODS[method].curriculum


def starts_from_source(method: str) -> bool:
    """A method whose initial policy is the source unchanged (not Random, not PNN's fresh column, not a reset
    head): its first evaluation is the source's."""
    from eieo_jax.methods import METHODS

    m = METHODS.get(method)
    return bool(m and m.from_source and not m.reset_head and m.network.kind == "mlp")


def build(records: list[dict], methods: list[str], columns: list, column_of, threshold_of) -> dict:
    """``{column: {method: Cell}}`` from records; ``column_of(record)`` picks the column (e.g. the size)."""
    out = {}
    for col in columns:
        out[col] = {m: cell([r for r in records if r["method"] == m and column_of(r) == col], threshold_of)
                    for m in methods}
    return out


def _paper_text(value, letters="") -> str:
    if value is None:
        return "> budget"
    sup = f" ^{letters}" if letters else ""
    return f"{value[0]:g} ± {value[1]:g}{sup}"


def markdown(table: dict, methods: list[str], columns: list, column_name, paper=None, paper_letters=None,
             title: str = "") -> str:
    """One row per method; per column our cell and (if given) the paper's value beside it. ``paper``:
    ``{method: {column: (mean, std) | None}}``; ``paper_letters``: ``{(method, column): letters}``."""
    head = ["method"]
    for c in columns:
        head += [f"{column_name(c)} (ours)"] + ([f"{column_name(c)} (paper)"] if paper else [])
    lines = ([f"**{title}**", ""] if title else []) + ["| " + " | ".join(head) + " |",
                                                      "|" + "---|" * len(head)]
    for m in methods:
        row = [LABELS.get(m, m)]
        for c in columns:
            letters = significance(table[c], m) if is_ours(m) else ""
            row.append(table[c][m].text(letters))
            if paper:
                pl = (paper_letters or {}).get((m, c), "")
                row.append(_paper_text(paper[m][c], pl) if c in paper.get(m, {}) else "–")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def latex(table: dict, methods: list[str], columns: list, column_name, paper=None, paper_letters=None,
          caption: str = "") -> str:
    def tex(text: str) -> str:
        text = text.replace("±", r"$\pm$").replace("> ", r"$>$ ")
        if "^" in text:
            body, rest = text.split(" ^", 1)
            letters, tail = (rest.split(" ", 1) + [""])[:2]
            text = f"{body}$^{{{letters}}}$ {tail}".strip()
        return text

    ncol = len(columns) * (2 if paper else 1)
    lines = [r"\begin{table}[t]", r"\centering", r"\begin{tabular}{l" + "c" * ncol + "}", r"\toprule"]
    head = ["Method"]
    for c in columns:
        head += [f"{column_name(c)} (ours)"] + ([f"{column_name(c)} (paper)"] if paper else [])
    lines.append(" & ".join(head) + r" \\")
    lines.append(r"\midrule")
    for m in methods:
        row = [LATEX_LABELS.get(m, m)]
        for c in columns:
            row.append(tex(table[c][m].text(significance(table[c], m) if is_ours(m) else "")))
            if paper:
                pl = (paper_letters or {}).get((m, c), "")
                row.append(tex(_paper_text(paper[m][c], pl)) if c in paper.get(m, {}) else "--")
        lines.append(" & ".join(row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{caption}}}", r"\end{table}"]
    return "\n".join(lines)


# ---- the curriculum's stages, and the reference's own counting ---------------------------------------------

def relaxed_crossing(record: dict) -> int | None:
    """Env steps at the first evaluation of the relaxed stage (stage 0) whose trajectory is in the target class
    (every barrier's code, where the record names a ``target_class``); None if it never was, or the record has
    no class history or no class requirement."""
    h, want = record["history"], record.get("target_class")
    if not want or "stage_class" not in h:
        return None
    want = np.asarray(want).reshape(1, -1)
    seen = np.asarray(h["stage_class"]).reshape(len(h["steps"]), -1)
    hit = np.nonzero((np.asarray(h["stage"]) == 0) & np.all((want == 0) | (seen == want), axis=1))[0]
    return int(h["steps"][hit[0]]) if hit.size else None


def relaxed_crossings(records: list[dict], fraction: float = 0.2) -> dict:
    """How fast the relaxed stages reach the target class: ``n`` runs with a capped relaxed stage and a class
    requirement, ``within`` those that reached it within ``fraction`` of the cap, ``steps`` each run's
    :func:`relaxed_crossing` (None: never in the relaxed stage)."""
    rs = [r for r in records if r.get("stage_caps") and r["stage_caps"][0] and r.get("target_class")
          and "stage_class" in r["history"]]
    steps = [relaxed_crossing(r) for r in rs]
    within = sum(x is not None and x <= fraction * r["stage_caps"][0] for x, r in zip(steps, rs))
    return {"n": len(rs), "within": within, "fraction": fraction, "steps": steps}


def per_source_markdown(records: list[dict], methods: list[str], columns: list, column_name, threshold_of) -> str:
    """Per transfer method and column: successes per source (records' ``source_index``) beside the pooled cell,
    so a result that hangs on one source shows."""
    lines, width = [], 0
    for m in methods:
        for c in columns:
            rs = [r for r in records if r["method"] == m and r["column"] == c and r.get("source_index") is not None]
            idx = sorted({r["source_index"] for r in rs})
            if len(idx) < 2:
                continue
            width = max(width, max(idx) + 1)
            per = []
            for j in range(max(idx) + 1):
                cj = cell([r for r in rs if r["source_index"] == j], threshold_of)
                per.append(f"{cj.successes}/{cj.n}" + (f" ({cj.scores.mean() / 1000:.1f} k)" if cj.n else ""))
            lines.append((m, c, per, cell(rs, threshold_of).text()))
    if not lines:
        return ""
    head = ["", "**Per source** (successes / runs and mean steps ×1000, failures at the budget; seed i uses source "
                "i mod K)", "",
            "| method | column | " + " | ".join(f"source {j}" for j in range(width)) + " | pooled |",
            "|---|---|" + "---|" * (width + 1)]
    body = [f"| {LABELS.get(m, m)} | {column_name(c)} | " + " | ".join(per + [""] * (width - len(per)))
            + f" | {pooled} |" for m, c, per, pooled in lines]
    return "\n".join(head + body) + "\n"


def stage_summary_markdown(records: list[dict], methods: list[str], columns: list, column_name) -> str:
    """Per Ours variant and column: how far the runs got through their stages and why each stage ended."""
    lines = []
    for m in [m for m in methods if is_ours(m)]:
        for c in columns:
            rs = [r for r in records if r["method"] == m and r["column"] == c and r.get("stage_end_reasons")]
            if not rs:
                continue
            n_st = [len(r["stage_thresholds"] or [0]) for r in rs]
            reached = [r["final_stage"] for r in rs]
            reasons = [x for r in rs for x in r["stage_end_reasons"] if x]
            relax = [r["stage_end_steps"][0] for r in rs if r["stage_end_steps"][0] >= 0]
            cross = relaxed_crossings(rs)
            lines.append(f"| {LABELS.get(m, m)} | {column_name(c)} | "
                         f"{np.mean(reached) + 1:.1f} of {np.mean(n_st):.0f} | "
                         f"{sum(r['final_stage'] == n - 1 for r, n in zip(rs, n_st))}/{len(rs)} | "
                         f"{reasons.count('threshold')} / {reasons.count('plateau')} / {reasons.count('cap')} | "
                         f"{(np.mean(relax) / 1000 if relax else float('nan')):.1f} | "
                         f"{cross['within']}/{cross['n']} | "
                         f"{np.mean([r.get('rollbacks', 0) for r in rs]):.1f} |")
    if not lines:
        return ""
    head = ["", "**Ours' stages** (mean stage reached; runs in the target stage; stage ends by threshold / "
                "plateau / cap, summed over runs; mean env steps ×1000 of the relaxed stage; runs whose relaxed "
                "stage was in the target class within 20 % of its cap; rollbacks per run)", "",
            "| method | column | stage reached | in target stage | ends T / P / C | relaxed stage | in target ≤ 20 % "
            "cap | rollbacks |",
            "|---|---|---|---|---|---|---|---|"]
    return "\n".join(head + lines) + "\n"


def reference_count(record: dict, margin: float) -> dict:
    """The reference's after-the-fact count (``compute_iterations.py``, SPEC §1.3) of one run's history.

    Per stage ``k`` (a run without a curriculum has one), among its evaluations within its fixed steps, the
    steps since the stage began of the first one with return > (stage max − ``margin``) or ≥ the stage's
    threshold (``record["count_thresholds"]``); summed over stages. Returns ``counted`` (that sum), ``spent``
    (env steps consumed up to the last stage's counted checkpoint — every earlier stage in full), ``final_ok``
    (the last stage reached its threshold) and ``stages_ok`` (stages whose maximum reached their threshold) of
    ``n_stages``."""
    h = record["history"]
    steps, stage = np.asarray(h["steps"]), np.asarray(h["stage"])
    rets = np.asarray([-np.inf if x is None else x for x in h["stage_return"]], float)
    thr = record.get("count_thresholds") or [record["threshold"]]
    caps = record.get("stage_caps") or [record["budget"]] * len(thr)
    counted, start, stages_ok, final_ok, spent = 0, 0, 0, False, None
    for k in range(len(thr)):
        idx = np.nonzero(stage == k)[0]
        if not idx.size:
            break
        in_stage = steps[idx] - start
        keep = in_stage <= (caps[k] if caps[k] > 0 else np.inf)
        idx, in_stage = idx[keep], in_stage[keep]
        if not idx.size:  # no checkpoint within the stage's steps (a cap shorter than an evaluation period)
            break
        best = rets[idx].max()
        ok = (rets[idx] > best - margin) | (rets[idx] >= thr[k])
        first = int(in_stage[np.argmax(ok)])
        counted += first
        stages_ok += bool(best >= thr[k])
        if k == len(thr) - 1:
            final_ok, spent = bool(best >= thr[k]), start + first
        start = int(steps[idx[-1]]) if k < len(thr) - 1 else start
    return {"counted": counted, "spent": spent, "final_ok": final_ok, "stages_ok": stages_ok, "n_stages": len(thr)}


def reference_counts(records: list[dict], margin: float) -> dict:
    """``{(method, column): [reference_count, ...]}`` over the records."""
    out: dict = {}
    for r in records:
        if not r.get("failed"):
            out.setdefault((r["method"], r["column"]), []).append(reference_count(r, margin))
    return out


def reference_markdown(counts: dict, methods: list[str], columns: list, column_name, paper=None,
                       protocol: str = "reference") -> str:
    """The reference's count (its rule, after the fact) beside the steps actually spent: under ``--protocol
    reference`` its own table; under another protocol the same count applied to that protocol's runs (the
    paper's way of counting, to set beside its numbers)."""
    def ms(xs, of=None):
        xs = np.asarray([x for x in xs if x is not None], float) / 1000
        if not xs.size:
            return "–"
        text = f"{xs.mean():.1f} ± {xs.std(ddof=1) if len(xs) > 1 else 0.0:.1f}"
        return text if of is None or len(xs) == of else f"{text} ({len(xs)} of {of})"

    what = ("**The reference's own count** (``--protocol reference``; SPEC §1.3)" if protocol == "reference" else
            f"**The paper's count, after the fact, of these {protocol}-protocol runs** (the reference's "
            "``compute_iterations.py`` rule, SPEC §1.3, on each run's history; the cells above count every step "
            "spent)")
    lines = ["", what + ": per stage the first checkpoint "
             "within the margin of that stage's maximum or at its threshold, summed over stages (×1000 steps), "
             "beside the env steps actually spent up to that checkpoint of the last stage, and how many runs' last "
             "stage ever reached the threshold / how many stages did (mean)."
             + ("" if protocol == "reference" else " An online run that succeeded or stopped before its last stage "
                "has no checkpoint there: its spent steps are left out (\"k of n\")."), "",
             "| method | column | counted | paper | spent | last stage ≥ threshold | stages ≥ threshold |",
             "|---|---|---|---|---|---|---|"]
    for m in methods:
        for c in columns:
            cs = counts.get((m, c))
            if not cs:
                continue
            pv = (paper or {}).get(m, {}).get(c, "–") if paper else "–"
            ptxt = "> budget" if pv is None else pv if isinstance(pv, str) else f"{pv[0]:g} ± {pv[1]:g}"
            lines.append(f"| {LABELS.get(m, m)} | {column_name(c)} | {ms([x['counted'] for x in cs])} | {ptxt} | "
                         f"{ms([x['spent'] for x in cs], len(cs))} | {sum(x['final_ok'] for x in cs)}/{len(cs)} | "
                         f"{np.mean([x['stages_ok'] for x in cs]):.1f} of {cs[0]['n_stages']} |")
    return "\n".join(lines) + "\n"


def sanity_markdown(rows: dict, column_name=str, episodes: int = 1) -> str:
    """The sanity rows under a physics table: per column, each policy that must fail (the zero action, a uniform
    sample, a table's own such as the Ant standing still): its mean return, class and whether the table's rule
    would count it a success."""
    if not rows:
        return ""
    names = list(next(iter(rows.values())))
    label = {"zero": "zero action", "uniform": "uniform random"}
    cell = lambda r: f"{r['return']:.2f} ({r['class']}) " + ("**passes**" if r["success"] else "fails")  # noqa: E731
    lines = [f"\n**Sanity** (policies that must fail, scored by the table's rule on the target task; mean return of "
             f"{episodes} episode(s), class, verdict)\n", "| column | " + " | ".join(label.get(n, n) for n in names)
             + " |", "|---|" + "---|" * len(names)]
    lines += [f"| {column_name(c)} | " + " | ".join(cell(r[n]) for n in names) + " |" for c, r in rows.items()]
    bad = [f"{column_name(c)} {name}" for c, r in rows.items() for name, v in r.items() if v["success"]]
    if bad:
        lines.append(f"\nWARNING: the success rule passes a policy that does nothing useful ({', '.join(bad)}): this "
                     "table does not measure transfer there.")
    return "\n".join(lines) + "\n"
