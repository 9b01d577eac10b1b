"""The sweep's report: the table (Markdown and LaTeX, with the stage summary, the per-source rows, the reference's
counted steps and the null-policy sanity rows), the figures and ``summary.json``'s contents, from the records of
one planned grid.
"""

from __future__ import annotations

from pathlib import Path

import jax

from experiments.pipeline import sources
from experiments.pipeline.plan import GridPlan, Prepared, Settings, _has_paper, _key, _tag
from experiments.report import runs as runs_file
from experiments.report import scoring, survival


def report(s: Settings, tdef, prep: Prepared, plan: GridPlan, store, argv: dict, parts=None) -> dict:
    """The table (Markdown, LaTeX; the reference protocol adds counted vs spent steps), figures, summary.
    ``parts``: the :class:`experiments.parts.Parts` of a table built in parts, whose earlier runs join the
    paper-style cells and the verdicts (their histories are not kept, so the other blocks show this process's)."""

    from experiments.report import plots  # matplotlib only when the report draws

    wanted = set(plan.wanted)
    records = [r for r in store.load() if r["run_id"] in wanted]
    cols = [_tag(c) for c in s.columns]
    imported = parts.imported(plan.wanted, {r["run_id"] for r in records}) if parts is not None else []
    compact = [runs_file.compact(r) for r in records] + imported
    table = scoring.build_from_runs(compact, s.methods, cols)
    label = {_tag(c): tdef.column_label(c) for c in s.columns}
    paper = {m: {_tag(c): v for c, v in by_col.items()} for m, by_col in tdef.paper.items()}
    letters = {(m, _tag(c)): v for (m, c), v in tdef.paper_letters.items()}
    fmt = dict(column_name=lambda c: label[c], paper=paper, paper_letters=letters)
    md = scoring.markdown(table, s.methods, cols, title=tdef.title, **fmt)
    thr_line = ", ".join(f"{k}: {v:.2f}" + (f" (paper {tdef.paper_threshold(prep.tasks[k]):.2f})"
                                            if s.calibrate and _has_paper(tdef, prep.tasks[k]) else "")
                         for k, v in prep.threshold.items())
    margin = tdef.margin
    rule_text = ("return ≥ threshold" + (f" − {margin:g}" if margin else "") + " (the reference's rule)"
                 if s.return_only else "return ≥ threshold" + (f" − {margin:g}" if margin else "")
                 + (" with the trajectory in the target homotopy class" if prep.base.eval_episodes == 1 else
                    f" (the mean of {prep.base.eval_episodes} episodes) with more than half of those episodes in "
                    "the target homotopy class"))
    md += (f"\n\nSuccess: {rule_text}, counting every env step spent (relaxed and every curriculum stage "
           f"included). Thresholds ({'calibrated' if s.calibrate else 'paper'}): {thr_line}. Budget {s.budget}; "
           f"{s.seeds} seeds; failed or unconverged runs count as the budget. Stage protocol: {s.protocol}"
           f"{_protocol_note(s)}.{plateau_note(s, prep)}\n")
    md += "".join(f"\n**Warning**: {w}.\n" for w in prep.warnings)  # suspect thresholds (plan.threshold_warnings)
    md += scoring.stage_summary_markdown(records, s.methods, cols, column_name=lambda c: label[c])
    md += scoring.per_source_markdown(records, s.methods, cols, lambda c: label[c], lambda r: r["threshold"])
    if s.protocol == "reference" or tdef.reference_margin > 0:  # the tables whose reference has a margin rule
        ref = scoring.reference_counts(records, tdef.reference_margin)
        md += scoring.reference_markdown(ref, s.methods, cols, column_name=lambda c: label[c], paper=paper,
                                         protocol=s.protocol)
    for (arch, skey), why in prep.missing.items():
        md += f"\nNo source for {skey} ({arch}): its transfer cells are empty. {why}\n"
    sanity = score_null_policies(s, tdef, prep) if tdef.sanity_rows else {}
    md += scoring.sanity_markdown(sanity, column_name=lambda c: label[c], episodes=prep.base.eval_episodes)
    if imported:
        md += (f"\n**Built in parts** ({parts.directory}): the cells above and the verdicts below join "
               f"{len(imported)} run(s) of earlier parts to the {len(records)} trained here; the stage, per-source, "
               f"reference and sanity blocks and the learning-curve figures show the runs trained here. Parts: "
               + ", ".join(f"{m['part']} ({m['runs']} runs, {m['commit']})" for m in parts.summary()) + ".\n")
    # the verdicts: survival analysis of the compact per-run file (small enough to commit with a snapshot)
    runs_file.write_runs(s.out / "runs.jsonl.gz", compact)
    analysis = survival.analyse(compact, paper=tdef.paper, paper_letters=tdef.paper_letters, columns=cols)
    md += ("\nThe table above follows the paper's convention (mean ± std of steps with failures at the budget, "
           "Welch letters); the verdicts below treat a run that did not succeed as censored at the steps it spent "
           "(`experiments.report.survival`; figure `survival.png`).\n\n")
    md += analysis.markdown(lambda c: label.get(c, c))
    (s.out / "table.md").write_text(md)
    (s.out / "table.tex").write_text(scoring.latex(table, s.methods, cols, caption=tdef.title, **fmt))
    print(md, flush=True)
    verdict_lines = analysis.verdict_lines(lambda c: label.get(c, c))
    print("\n".join(["== verdicts (log-rank stratified by source, Holm over each column's baselines, "
                      f"α = {analysis.alpha:g})"] + verdict_lines), flush=True)
    figures = plots.table_figures(tdef, records, s.methods, s.columns, s.out) if s.plots else []
    if s.plots and compact:
        figures.append(str(survival.plot_survival(compact, s.out / "survival.png", title=tdef.title, columns=cols,
                                                  column_label=lambda c: label.get(c, c))))
    return {"table": tdef.name, "protocol": s.protocol, "columns": cols, "methods": s.methods, "seeds": s.seeds,
            "budget": s.budget, "thresholds": prep.threshold, "n_records": len(records), "figures": figures,
            "devices": jax.device_count(), "missing_sources": {str(k[1]): v for k, v in prep.missing.items()},
            "cells": {m: {c: table[c][m].summary() for c in cols} for m in s.methods},
            "policy": s.policy, "sanity": sanity,
            "verdict": {**analysis.to_json(), "verdict_lines": verdict_lines},
            "parts": parts.summary() if parts is not None else None, "n_imported_runs": len(imported),
            "sources": {f"{_tag(skey)} {arch}": [{f: src.meta.get(f) for f in ("seed", "best_return", "check", "digest",
                                                                               "rounds")} for src in found]
                        for (arch, skey), found in prep.source_of.items()},
            "argv": {k: (str(v) if isinstance(v, Path) else v) for k, v in argv.items() if k != "columns"}}


def score_null_policies(s: Settings, tdef, prep: Prepared) -> dict:
    """Per column, the zero-action and uniform-random policies scored by the table's rule on its target task
    (:func:`experiments.pipeline.sources.sanity_check`): ``{column tag: {"zero": …, "uniform": …}}``."""

    rows = {}
    for col in s.columns:
        target_code = None if s.return_only else tdef.class_codes(col)[0]
        rows[_tag(col)] = sources.sanity_check(
            prep.env, tdef.target_task(prep.env, col), prep.threshold[tdef.success_task(col).name] - tdef.margin,
            target_code, prep.base.eval_episodes, _key(f"{tdef.name}/sanity/{_tag(col)}"), tdef.class_name,
            extra=tdef.sanity_policies(prep.env, col))
    return rows


#: the plateau window × evaluation period should stay within this share of the budget: a window as long as a stage's
#: cap makes every plateau end at the cap, and the steps of a relaxed stage a constant of the protocol
PLATEAU_SHARE = 0.05


def plateau_window_steps(s: Settings, prep: Prepared) -> int:
    """Env steps of the online protocol's plateau window: ``W`` evaluations × the steps between two evaluations."""
    from eieo_jax.curriculum import StageRule

    window = int(StageRule.online(**s.rule).plateau_window)
    return window * prep.base.eval_every * prep.base.batch_size


def plateau_note(s: Settings, prep: Prepared) -> str:
    """The plateau window in env steps against the budget and the stage cap, under the online protocol (a warning
    where it exceeds :data:`PLATEAU_SHARE` of the budget)."""
    if s.protocol != "online":
        return ""
    steps, cap = plateau_window_steps(s, prep), (s.stage_cap or float("inf")) * s.budget  # --stage-cap 0: none
    note = (f" Plateau window: {steps / 1000:g} k env steps, {steps / s.budget:.1%} of the budget"
            + (f" (stage cap {cap / 1000:g} k)" if s.stage_cap else " (no stage cap)"))
    if steps > PLATEAU_SHARE * s.budget:
        note += (f"; **more than {PLATEAU_SHARE:.0%} of the budget**: a stage that plateaus at once still runs "
                 f"{min(steps, cap) / 1000:g} k steps, so a curriculum's steps are partly a constant of the protocol")
    return note + "."


def _protocol_note(s: Settings) -> str:
    note = PROTOCOL_NOTES[s.protocol]
    if s.protocol == "online" and s.rule.get("relax_gate") == "left":
        note = note.replace("counts only in the target class", "counts only once it has left the source class")
    if s.protocol == "online" and s.rule.get("plateau_window") is not None:
        note = note.replace("at a plateau", f"at a plateau ({s.rule['plateau_window']} evaluations)")
    if s.protocol == "online" and s.rule.get("relax_streak"):
        note = note.replace("counts only in the target class",
                            f"counts only after {s.rule['relax_streak']} evaluations in a row in the target class")
    if s.protocol == "online" and s.rule.get("relax_return") is False:
        note = note.replace(" and at or above its threshold", "")
    return note


PROTOCOL_NOTES = {
    "online": " (a stage ends at its threshold, at a plateau or at its cap — the relaxed stage's plateau counts only "
              "in the target class and at or above its threshold —, and the next starts from the stage-best "
              "parameters; eieo_jax.curriculum)",
    "threshold": " (every stage ends only at its threshold, as in earlier versions)",
    "reference": " (fixed steps per stage as the reference's code; the steps it counted are in the second table)",
}
