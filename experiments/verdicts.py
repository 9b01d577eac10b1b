"""The verdicts of a sweep's runs, on their own: ``python -m experiments.verdicts RUNS [--out DIR]``.

Reads a sweep's ``runs.jsonl.gz`` (or ``results.jsonl``; a snapshot's ``<name>_runs.jsonl.gz``), prints the survival
analysis of :mod:`experiments.report.survival` (the verdict per column, with the paper's claims from the table
module named by the runs) and writes ``survival.png`` and ``survival.json``. An entry point on top of the report
and the tables (``tests/test_structure.py``'s layers), so that the report never imports a table.
"""

from __future__ import annotations

from pathlib import Path

from experiments.report.survival import ALPHA, analyse, plot_survival


def main(argv=None) -> dict:
    """``python -m experiments.verdicts RUNS [--out DIR]``: print the verdicts of a sweep's runs
    (``runs.jsonl.gz`` or ``results.jsonl``), write ``survival.png`` and ``survival.json`` to DIR (default: beside
    RUNS). The paper's claims come from the table module named by the runs' ``table`` (``--no-paper``: none)."""
    import argparse
    import json

    from experiments.report import runs as runs_file

    ap = argparse.ArgumentParser(prog="python -m experiments.verdicts", description=main.__doc__)
    ap.add_argument("runs", type=Path, help="runs.jsonl.gz or results.jsonl of one table")
    ap.add_argument("--out", type=Path, default=None, help="folder for survival.png and survival.json")
    ap.add_argument("--alpha", type=float, default=ALPHA)
    ap.add_argument("--no-paper", action="store_true", help="no paper claims (skips importing the table module)")
    ap.add_argument("--no-power", action="store_true", help="skip the runs-for-80 %%-power simulation")
    args = ap.parse_args(argv)
    runs = runs_file.load(args.runs)
    if not runs:
        ap.error(f"{args.runs} holds no runs")
    out = args.out or args.runs.parent
    out.mkdir(parents=True, exist_ok=True)
    table = next((r.get("table") for r in runs if r.get("table")), None)
    tdef = None if args.no_paper or table is None else _table_def(table)
    label = _column_label(tdef)
    analysis = analyse(runs, paper=tdef.paper if tdef else None, paper_letters=tdef.paper_letters if tdef else None,
                       alpha=args.alpha, power=not args.no_power)
    md = analysis.markdown(label)
    print(md, flush=True)
    figure = plot_survival(runs, out / "survival.png", title=getattr(tdef, "title", table or ""),
                           column_label=label)
    summary = {**analysis.to_json(), "verdict_lines": analysis.verdict_lines(label), "figure": str(figure)}
    (out / "survival.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    return summary


def _table_def(name: str):
    """The table's definition (imports its env module), or None for a table the sweep does not know."""
    from experiments.tables import table_def

    try:
        return table_def(name)
    except (KeyError, ValueError):
        return None


def _column_label(tdef):
    """A column tag's label by the table (its own tag where the table cannot parse it)."""
    def label(tag: str) -> str:
        try:
            return tdef.column_label(tdef.parse_column(tag))
        except Exception:  # noqa: BLE001  an unknown tag keeps its text
            return tag
    return label if tdef is not None else str


if __name__ == "__main__":
    main()
