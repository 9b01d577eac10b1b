"""The command line refuses, before any training, every combination a later stage would refuse, every numeric flag
out of its range (NaN and ±inf included) and empty paths; it notes the flags the chosen protocol ignores and a
budget that is not a whole number of evaluation periods (issue 45, item 2)."""

import pytest

from experiments import sweep
from experiments.pipeline import execute, plan

REFUSED = [
    # combinations that used to train phase 1 first
    (["nav1", "--protocol", "reference", "--curriculum", "auto-barrier"],
     "--curriculum auto-barrier: the reference protocol has no automatic barrier curriculum"),
    (["fetch", "--curriculum", "auto-barrier"], "table fetch has no 'auto-barrier' schedule"),
    (["lunar", "--curriculum", "auto-barrier"], "table lunar has no 'auto-barrier' schedule"),
    (["fetch", "--protocol", "reference"], "--protocol reference with method ours on table fetch: the Fetch reference"),
    (["ant", "--protocol", "reference"], "the Ant reference ran every stage until its threshold"),
    (["feeding", "--protocol", "reference"], "the Feeding reference ran 2 M steps per stage"),
    (["nav1", "--stop-at-success", "--distributed", "localhost:12355,2,0"], "--stop-at-success needs one process"),
    # numbers out of range, NaN, ±inf
    (["nav1", "--stage-cap", "inf"], "--stage-cap must be a finite number in [0, 1], got inf"),
    (["nav1", "--stage-cap", "2"], "--stage-cap must be a finite number in [0, 1], got 2"),
    (["nav1", "--checkpoint-every", "-5"], "--checkpoint-every must be a finite number >= 0, got -5"),
    (["nav1", "--tracking", " "], "--tracking is empty"),
    (["nav1", "--checkpoint-every", "nan"], "--checkpoint-every must be a finite number >= 0, got nan"),
    (["nav1", "--plateau-delta", "inf"], "--plateau-delta must be a finite number >= 0, got inf"),
    (["nav1", "--rollback-drop=-inf"], "--rollback-drop must be a finite number >= 0, got -inf"),
    (["nav1", "--distributed-timeout", "0"], "--distributed-timeout must be a finite number of seconds > 0"),
    # empty paths (they wrote into the working directory) and contradictions
    (["nav1", "--out", ""], "--out is empty"),
    (["nav1", "--cache-dir", ""], "--cache-dir is empty"),
    (["nav1", "--reuse", ""], "--reuse is empty"),
    (["nav1", "--xla-cache", "x", "--no-xla-cache"], "--xla-cache x and --no-xla-cache contradict each other"),
    (["nav1", "--relax-left", "--relax-by-return"],
     "--relax-left (the old spelling of --relax-gate left) contradicts --relax-gate none"),
    (["nav1", "--relax-gate", "left", "--watch-target", "--plateau-watch", "stage"],
     "--watch-target (the old spelling of --plateau-watch stage+target) contradicts --plateau-watch stage"),
    (["nav1", "--relax-return", "off", "--return-only"], "--relax-return gates the relaxed stage's plateau, and "
                                                         "--return-only drops the homotopy class"),
    (["nav1", "--relax-gate", "class", "--return-only"], "--relax-return gates the relaxed stage's plateau, and "
                                                         "--return-only drops the homotopy class"),
    (["nav1", "--relax-gate", "none", "--relax-streak", "2"],
     "--relax-streak needs a relaxed gate, and --relax-gate none takes the gate of the relaxed plateau away"),
    (["nav1", "--distributed", "no-such-host.invalid:12355,2,0"], "cannot resolve the host 'no-such-host.invalid'"),
]


@pytest.mark.parametrize("argv,message", REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_a_refused_input_is_one_line_and_exit_2_before_any_training(argv, message, capsys, monkeypatch):
    def trained(*a, **k):
        raise AssertionError("the sweep started before refusing its input")

    monkeypatch.setattr(execute, "run_table", trained)
    for var in ("SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(SystemExit) as exc:
        sweep.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert len([line for line in err.splitlines() if line.startswith("python -m experiments.sweep: error:")]) == 1


NOTED = [
    (["nav1", "--protocol", "threshold", "--plateau-window", "3", "--relax-gate", "left"],
     "note: --plateau-window, --relax-gate: online-protocol stage flags, ignored under --protocol threshold"),
    (["nav1", "--watch-target"], "note: --watch-target is now spelt --plateau-watch stage+target"),
    (["nav1", "--methods", "finetune", "--stage-cap", "0.5"],
     "note: --stage-cap: stage flags, ignored (no method of this sweep has curriculum stages)"),
    (["nav1", "--rollback-drop", "0.1"], "note: --rollback-drop is ignored while the rollback window is 0"),
    (["nav1", "--compile-ahead", "on"], "note: --compile-ahead on is ignored without --stop-at-success"),
    (["nav2", "--paper-thresholds"], "note: --paper-thresholds: ignored, table nav2 always uses the paper's"),
    (["nav1", "--budget", "1000"], "note: --budget 1000 is not a whole number of table nav1's evaluation periods "
                                   "(128 env steps): each run trains 896"),
]


@pytest.mark.parametrize("argv,message", NOTED, ids=[" ".join(a) for a, _ in NOTED])
def test_an_ignored_flag_gets_a_one_line_note(argv, message, capsys):
    sweep.parse_args(argv)
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_accepted_defaults_print_nothing(capsys):
    for argv in (["nav1"], ["fetch", "--quick", "--protocol", "reference"], ["nav1", "--curriculum", "auto-barrier"]):
        sweep.parse_args(argv)
    assert capsys.readouterr().err == ""


RULE_ARGS = {"plateau_window": ["--plateau-window", "7"], "plateau_delta": ["--plateau-delta", "0.05"],
             "rollback_window": ["--rollback-window", "4"], "rollback_drop": ["--rollback-drop", "0.5"],
             "from_best": ["--from-best", "off"], "relax_gate": ["--relax-gate", "left"],
             "relax_return": ["--relax-return", "off"], "relax_streak": ["--relax-streak", "3"],
             "stage_gate": ["--stage-gate", "left"], "plateau_watch": ["--plateau-watch", "stage+target"]}


def test_each_stage_rule_flag_sets_its_stagerule_field_and_no_other():
    """The stage-rule flags map one to one onto ``StageRule``'s fields (all but ``scale``, the table's threshold),
    and the spellings before 2026-12-25 build the same rule as the new ones."""
    import dataclasses

    import numpy as np

    from eieo_jax.curriculum import StageRule

    tdef = sweep.table_def("nav1")
    fields = {f.name for f in dataclasses.fields(StageRule)} - {"scale"}
    assert set(plan.RULE_FLAGS) == fields == set(RULE_ARGS)

    def rule(argv):
        return StageRule.online(scale=60.0, **plan.resolve(sweep.parse_args(["nav1", *argv]), tdef).rule)

    base = rule([])
    for name, argv in RULE_ARGS.items():
        changed = {f for f in fields if not np.array_equal(getattr(rule(argv), f), getattr(base, f))}
        assert changed == {name}, (argv, changed)
    for old, new in ((["--relax-left"], ["--relax-gate", "left"]), (["--relax-by-return"], ["--relax-gate", "none"]),
                     (["--watch-target"], ["--plateau-watch", "stage+target"]),
                     (["--relax-gate", "class"], ["--relax-return", "off"])):
        a, b = rule(old), rule(new)
        assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields), old


def test_a_class_only_relaxed_gate_is_a_rule_field_not_an_infinite_threshold():
    """``--relax-return off`` keeps the relaxed row's threshold and says so in the rule (until 2026-12-25 it was
    ``+inf`` in curriculum row 0); without a relaxed gate the row is ``+inf`` (no threshold), as before."""
    tdef = sweep.table_def("nav1")
    for argv, gate, want in ((["--relax-return", "off"], False, 1.0), ([], True, 1.0),
                             (["--relax-gate", "none"], True, float("inf"))):
        s = plan.resolve(sweep.parse_args(["nav1", *argv]), tdef)
        thr, _, rule, _ = plan.stage_protocol(s, tdef.spec([1], ("paper",), s.budget), tdef.plan(1, "paper", s.budget),
                                              [1.0, 2.0, 3.0], 3.0)
        assert thr[0] == want and bool(rule.relax_return) is gate, argv


def test_a_stage_cap_of_0_is_no_cap_not_the_128_step_floor():
    tdef = sweep.table_def("nav1")
    for cap, want in (("0", [0, 0, 0]), ("0.25", [64000] * 3)):
        s = plan.resolve(sweep.parse_args(["nav1", "--stage-cap", cap]), tdef)
        stage_plan = tdef.plan(1, "paper", s.budget)
        assert plan.stage_protocol(s, tdef.spec([1], ("paper",), s.budget), stage_plan, [1.0, 2.0, 3.0],
                                   3.0)[1] == want


def test_every_table_runs_every_baseline_and_only_the_curricula_it_plans(monkeypatch, capsys):
    import dataclasses

    import eieo_jax as ej

    new = dataclasses.replace(ej.METHODS["l2sp"], name="l2sp-strong", hp={"l2sp_alpha": 0.1}, label="L²-SP (0.1)")
    monkeypatch.setitem(ej.METHODS, "l2sp-strong", new)  # a new loss-term baseline: its Method only
    for table in ("nav1", "nav2", "lunar", "fetch", "feeding", "ant"):
        assert "l2sp-strong" in sweep.table_methods(sweep.table_def(table))
        assert sweep.parse_args([table, "--methods", "l2sp-strong"]).methods == ["l2sp-strong"]
    with pytest.raises(SystemExit):
        sweep.parse_args(["nav1", "--methods", "ours-forward"])  # Navigation 2's barrier-set schedule
    assert "table nav1 has no method(s) ['ours-forward']" in capsys.readouterr().err


def test_learner_flags_override_the_tables_options_and_only_when_given():
    """The Ant table starts at σ 0.135 (its ``ppo_options``); ``--init-std`` wins over it; a table without the
    option keeps PPOConfig's default."""
    def config(argv):
        return plan.base_config(plan.resolve(sweep.parse_args(argv), sweep.table_def(argv[0])),
                                sweep.table_def(argv[0]))

    assert config(["ant"]).init_std == 0.135 and config(["ant", "--init-std", "box"]).init_std == "box"
    assert config(["ant", "--init-std", "0.3"]).init_std == 0.3 and config(["nav1"]).init_std == "box"
    assert config(["nav1", "--protocol", "reference"]).init_std == "reference"
    with pytest.raises(SystemExit):
        sweep.parse_args(["nav1", "--init-std", "-1"])
