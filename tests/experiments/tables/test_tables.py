"""The counting rule and the table statistics on hand-made records."""

import numpy as np

from experiments.report import scoring


def _record(method, rets, budget=640, failed=False, size=1, threshold=60.0):
    steps = [128 * i for i in range(len(rets))]
    return {"method": method, "size": size, "budget": budget, "failed": failed, "threshold": threshold,
            "history": {"steps": steps, "target_return": rets}}


def test_steps_to_threshold_first_hit_and_never():
    h = {"steps": [0, 128, 256, 384], "target_return": [-5.0, 59.9, 60.0, 70.0]}
    assert scoring.steps_to_threshold(h, 60.0) == 256
    assert scoring.steps_to_threshold(h, 80.0) is None
    assert scoring.steps_to_threshold({"steps": [0], "target_return": [None]}, 0.0) is None


def test_failed_and_unconverged_runs_count_as_budget():
    recs = [_record("finetune", [0, 61, 62]), _record("finetune", [0, 0, 0]),
            _record("finetune", [0, 61, 62], failed=True)]
    c = scoring.cell(recs, lambda r: r["threshold"])
    np.testing.assert_array_equal(c.scores, [128, 640, 640])
    assert c.successes == 1 and c.over_budget
    assert c.diverged == 1 and c.text() == "> 0.64 (1/3, 1 diverged)"  # a diverged run is shown as such


def test_cell_text_mean_std_and_count():
    recs = [_record("ours", [0, 61]), _record("ours", [0, 0, 61]), _record("ours", [0, 0, 0])]
    c = scoring.cell(recs, lambda r: 60.0)
    assert not c.over_budget  # 2 of 3 succeeded
    scores = [128, 256, 640]
    assert c.text("lb") == f"{np.mean(scores) / 1000:.1f} ± {np.std(scores, ddof=1) / 1000:.1f} ^lb (2/3)"


def test_welch_letters():
    rng = np.random.default_rng(0)
    fast = scoring.Cell(rng.normal(50_000, 5_000, 10), 10, 256_000)
    slow = scoring.Cell(rng.normal(150_000, 5_000, 10), 10, 256_000)
    same = scoring.Cell(rng.normal(50_000, 5_000, 10), 10, 256_000)
    never = scoring.Cell(np.full(10, 256_000.0), 0, 256_000)
    cells = {"ours": fast, "pnn": same, "l2sp": slow, "bss": never, "finetune": fast}
    assert scoring.significance(cells) == "lb"
    assert not scoring.beats(slow, fast)


def test_markdown_and_latex_show_paper_values_beside_ours():
    recs = [_record(m, [0, 61], size=s) for m in ("ours", "bss") for s in (1, 7) for _ in range(2)]
    t = scoring.build(recs, ["ours", "bss"], [1, 7], lambda r: r["size"], lambda r: 60.0)
    paper = {"ours": {1: (117.4, 128.6), 7: (112.3, 111.3)}, "bss": {1: None, 7: None}}
    md = scoring.markdown(t, ["ours", "bss"], [1, 7], lambda s: f"size {s}", paper=paper,
                          paper_letters={("ours", 7): "lbf"})
    assert "| Ours | 0.1 ± 0.0 (2/2) | 117.4 ± 128.6 | 0.1 ± 0.0 (2/2) | 112.3 ± 111.3 ^lbf |" in md
    assert "> budget" in md
    tex = scoring.latex(t, ["ours", "bss"], [1, 7], lambda s: f"size {s}", paper=paper)
    assert r"\begin{tabular}" in tex and r"$\pm$" in tex


def test_steps_to_threshold_with_a_class_per_barrier():
    h = {"steps": [0, 128, 256, 384], "target_return": [3100.0, 3200.0, 3300.0, 3400.0],
         "target_class": [[1, 1], [1, 3], [1, 2], [1, 2]]}
    assert scoring.steps_to_threshold(h, 3000.0, [1, 2]) == 256  # LR needed: LL and L-through do not count
    assert scoring.steps_to_threshold(h, 3000.0, [2, 2]) is None
    assert scoring.steps_to_threshold(h, 3000.0) == 0


def test_every_ours_variant_gets_its_own_letters():
    fast = scoring.Cell(np.full(5, 40_000.0) + np.arange(5), 5, 300_000)
    never = scoring.Cell(np.full(5, 300_000.0), 0, 300_000)
    cells = {"ours-reward": fast, "ours-forward": never, "bss": never, "finetune": fast}
    assert scoring.significance(cells, "ours-reward") == "b"
    assert scoring.significance(cells, "ours-forward") == ""


def test_learning_curves_accept_runs_of_different_lengths(tmp_path):
    from experiments.report import plots

    long = _record("ours", [0.0, 10.0, 5.0, 30.0, 20.0])
    short = _record("ours", [0.0, 40.0])  # e.g. a two-phase run cut at the budget
    for r in (long, short):
        r["column"] = "1"
    np.testing.assert_array_equal(plots._best_so_far(long["history"], np.asarray([0, 128, 256, 384, 512])),
                                  [0.0, 10.0, 10.0, 30.0, 30.0])
    np.testing.assert_array_equal(plots._best_so_far(short["history"], np.asarray([0, 128, 512])), [0.0, 40.0, 40.0])
    path = plots.learning_curves([long, short], ["ours"], ["1"], {"1": 60.0}, tmp_path / "c.png",
                                 column_of=lambda r: r["column"])
    assert path.stat().st_size > 5_000


def test_reference_count_sums_the_first_checkpoint_near_each_stage_max():
    """Two stages: relaxed (steps 0..384) and target. Stage 0's max is 50; its first checkpoint within 10 of it
    is at 256. Stage 1 starts at 384; its evaluations at 512 (+128) reach 60 ≥ threshold 55."""
    rec = {"budget": 1024, "threshold": 55.0, "count_thresholds": [1e9, 55.0], "stage_caps": [384, 384],
           "history": {"steps": [0, 128, 256, 384, 512, 640, 768, 896],
                       "stage": [0, 0, 0, 0, 1, 1, 1, 1],
                       "stage_return": [0.0, 30.0, 45.0, 50.0, 60.0, 20.0, 58.0, 99.0]}}
    c = scoring.reference_count(rec, margin=10.0)
    assert c["counted"] == 256 + 128 and c["spent"] == 384 + 128
    assert c["final_ok"] and c["stages_ok"] == 1 and c["n_stages"] == 2
    # the last stage only counts within its fixed steps: 99 at +512 is outside the 384-step cap
    rec["history"]["stage_return"][4] = 0.0
    c = scoring.reference_count(rec, margin=10.0)
    assert c["counted"] == 256 + 384  # within 10 of the in-window max 58 first at +384
    assert c["final_ok"]  # 58 ≥ 55
    # a plain run is one stage over its budget
    plain = _record("random", [0.0, 10.0, 54.0, 56.0])
    plain["history"]["stage"] = [0, 0, 0, 0]
    plain["history"]["stage_return"] = plain["history"]["target_return"]
    assert scoring.reference_count(plain, margin=100.0)["counted"] == 0  # within 100 of the max at once


def test_the_papers_count_is_labelled_by_the_protocol_its_runs_used():
    """Under the online protocol the table shows the reference's count after the fact, beside the steps spent,
    named as such; under ``--protocol reference`` it is that protocol's own count."""
    rec = {"method": "ours", "column": "L-R", "budget": 1024, "threshold": 55.0, "count_thresholds": [1e9, 55.0],
           "stage_caps": [384, 384], "history": {"steps": [0, 128, 256, 384, 512], "stage": [0, 0, 0, 0, 1],
                                                 "stage_return": [0.0, 30.0, 45.0, 50.0, 60.0]}}
    counts = scoring.reference_counts([rec], margin=10.0)
    paper = {"ours": {"L-R": (80.46, 46.58)}}
    online = scoring.reference_markdown(counts, ["ours"], ["L-R"], str, paper=paper, protocol="online")
    assert "after the fact, of these online-protocol runs" in online
    assert "| Ours | L-R | 0.4 ± 0.0 | 80.46 ± 46.58 | 0.5 ± 0.0 | 1/1 | 1.0 of 2 |" in online
    assert "``--protocol reference``" in scoring.reference_markdown(counts, ["ours"], ["L-R"], str)
    short = dict(rec, history={k: v[:4] for k, v in rec["history"].items()})  # never reached its last stage
    both = scoring.reference_markdown(scoring.reference_counts([rec, short], margin=10.0), ["ours"], ["L-R"], str,
                                      protocol="online")
    assert "| 0.5 ± 0.0 (1 of 2) |" in both
    # a stage whose cap is shorter than an evaluation period has no checkpoint: the count stops there
    tiny = dict(rec, stage_caps=[64, 64], history={**rec["history"], "steps": [128, 256, 384, 512, 640]})
    assert scoring.reference_count(tiny, margin=10.0)["spent"] is None


def test_per_source_table_and_relaxed_crossing():
    recs = []
    for seed, rets in enumerate([[0, 61], [0, 0, 0], [0, 0, 61], [0, 61]]):
        r = _record("ours", rets)
        r.update(column="7", source_index=seed % 2, target_class=[1], stage_caps=[1280, 1280],
                 history={**r["history"], "stage": [0] * len(rets), "target_class": [1] * len(rets),
                          "stage_class": [2] + [1] * (len(rets) - 1)})
        recs.append(r)
    md = scoring.per_source_markdown(recs, ["ours"], ["7"], lambda c: f"size {c}", lambda r: 60.0)
    # source 0: seeds 0, 2 solved at 128 and 256; source 1: seed 1 never (budget 640), seed 3 at 128
    assert "| Ours | size 7 | 2/2 (0.2 k) | 1/2 (0.4 k) |" in md and "(3/4)" in md
    assert scoring.relaxed_crossing(recs[1]) == 128  # first stage-0 evaluation in class 1
    cross = scoring.relaxed_crossings(recs, fraction=0.2)  # 20 % of 1280 = 256
    assert cross["n"] == 4 and cross["within"] == 4
    never = dict(recs[0], history={**recs[0]["history"], "stage_class": [2, 2]})
    assert scoring.relaxed_crossing(never) is None
    assert scoring.per_source_markdown(recs[:1], ["ours"], ["7"], str, lambda r: 60.0) == ""  # one source: no table


def test_scoring_reads_the_class_fraction_with_the_loops_quorum():
    """The report's steps-to-threshold follows the loop's success rule: more than half of the evaluation's
    episodes in the target class (the history's fractions), not the last episode's class."""
    from eieo_jax.ppo import MAJORITY
    from experiments.report import scoring

    assert scoring.MAJORITY == MAJORITY
    history = {"steps": [0, 10, 20, 30], "target_return": [0.0, 5.0, 5.0, 5.0], "target_class": [1, 2, 2, 2],
               "target_class_fraction": [0.0, 0.5, 1.0, 1.0]}
    assert scoring.steps_to_threshold(history, 5.0, 2) == 20  # one of two episodes is not a majority
    assert scoring.steps_to_threshold(history, 5.0, None) == 10  # return only
    old = {k: v for k, v in history.items() if k != "target_class_fraction"}
    assert scoring.steps_to_threshold(old, 5.0, 2) == 10  # a record from before the fractions: its last episode
