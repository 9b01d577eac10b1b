import glob
import json
import statistics as st


def main() -> None:
    """Rewrite experiments/results/stage_rule_probe.md from the probe directories' records."""
    labels = {
     "results/stage_rule_probe": ("A", "9d34cb9", "relaxed stage: plateau alone (no gate)"),
     "results/stage_rule_probe2": ("B", "between 5d4b57c and a39726b", "relaxed plateau gated by 'left the source class'"),
     "results/stage_rule_probe3": ("C", "a39726b / abf97f1", "relaxed plateau gated by 'in the target class'"),
     "results/stage_rule_probe4": ("D", "cb71665", "relaxed plateau gated by 'in the target class' and its threshold (the final rule)"),
    }
    rows=[]
    for d,(v,commit,desc) in labels.items():
        groups={}
        for sub in sorted(glob.glob(d+"/nav*")):
            for l in open(sub+"/results.jsonl"):
                r=json.loads(l)
                key=(r["table"]+" "+r["column"], r["method"], r["protocol"], json.dumps(r["stage_rule"],sort_keys=True))
                groups.setdefault(key,[]).append(r)
        for (task,m,proto,rj),rs in groups.items():
            rule=json.loads(rj); budget=rs[0]["budget"]
            sc=[r["solved_at"] if r["solved_at"] is not None else budget for r in rs]
            ok=sum(r["solved_at"] is not None for r in rs)
            mean=sum(sc)/len(sc)/1000; sd=st.stdev(sc)/1000 if len(sc)>1 else 0
            relax=[r["stage_end_steps"][0] for r in rs if r["stage_end_steps"][0]>=0]
            rb=sum(r["rollbacks"] for r in rs)/len(rs)
            if proto=="threshold":
                w=dl=rbw="–"
            else:
                w,dl,rbw=rule["plateau_window"], round(rule["plateau_delta"]*100,2), rule["rollback_window"]
            rows.append((v, task.replace("nav1 7","nav1 size 7").replace("LL-LR","LL→LR"), m, proto, w, dl, rbw, "yes" if rule.get("watch_target") else "no", f"{mean:.1f} ± {sd:.1f} ({ok}/{len(rs)})", f"{(sum(relax)/len(relax)/1000 if relax else float('nan')):.1f}", round(rb,1)))
    rows.sort(key=lambda r:(r[1], r[2], r[0]))
    lines=["# Stage-rule probe (evidence for `StageRule.online`'s defaults)","",
    "Ours on the hardest Table 2 pair (Navigation 2 LL→LR, backward and reward schedules) and on Table 1's size 7,",
    "4 seeds each, budget 300 k / 256 k, steps ×1000 to success (return ≥ threshold in the target class; failures count",
    "as the budget), every env step counted. Command: `python -m experiments.probes.stage_rule_probe --seeds 4 --out <dir>",
    "[--tasks ...] [--settings ...]` (2-core CPU, sources and thresholds from one shared cache), run at four successive",
    "versions of the relaxed-stage rule:","", "| version | commit | relaxed stage |","|---|---|---|"]
    for d,(v,c,desc) in labels.items(): lines.append(f"| {v} | {c} | {desc} |")
    lines += ["","| version | task | method | protocol | W | δ % | rollback N | watch target | steps ×1000 (successes) | relaxed stage (×1000 steps, mean) | rollbacks/run |",
    "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows: lines.append("| "+" | ".join(map(str,r))+" |")
    lines += ["","`threshold` = the rule of earlier versions (every stage ends at its threshold only, class test on stages, next",
    "stage from the last parameters). Four seeds per cell: one or two successes are within noise; the defaults rest on",
    "what holds across both tasks (the docstring of `eieo_jax.curriculum.StageRule.online`): the gated relaxed plateau",
    "(D) and no rollback. Produced by `python experiments/probes/make_probe_table.py` from of the probe directories' `results.jsonl`",
    "(the raw records stay under `results/`, which is not committed)."]
    open("experiments/results/stage_rule_probe.md","w").write("\n".join(lines)+"\n")
    print(len(rows))


if __name__ == "__main__":
    main()
