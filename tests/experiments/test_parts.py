"""Tables built in parts (``experiments.parts``): earlier parts' runs count as done and join the table, this
process's part is written as its records are stored, and the parts' sources and thresholds seed a fresh cache
(a cache entry of the same name with other contents is refused). No training: records are built by hand."""

import json

import pytest

from experiments.parts import Parts, PartsConflict
from experiments.pipeline.store import ResultStore
from experiments.report import runs as runs_file, scoring


def _record(run_id, method, seed, solved_at, budget=1000):
    steps = [0, 500, 1000]
    ret = [0.0, 10.0 if solved_at == 500 else 0.0, 10.0 if solved_at is not None else 0.0]
    return {"run_id": run_id, "table": "t", "column": "1", "method": method, "seed": seed, "source": "abc/s0",
            "source_index": 0, "budget": budget, "threshold": 5.0, "target_class": None, "failed": False,
            "solved_at": solved_at, "history": {"steps": steps, "target_return": ret, "target_class": [1, 1, 1]}}


def test_a_later_part_skips_and_joins_the_runs_of_earlier_parts(tmp_path):
    first = Parts.open(tmp_path / "parts", ["t", "--seeds", "2"])
    store = first.wrap(ResultStore(tmp_path / "a" / "results.jsonl"))
    a = [_record("t/1/ours/s0", "ours", 0, 500), _record("t/1/ours/s1", "ours", 1, None)]
    store.append(a)
    manifest = json.loads((tmp_path / "parts" / f"{first.stem}.json").read_text())
    assert manifest["runs"] == 2 and "--seeds 2" in manifest["command"]

    later = Parts.open(tmp_path / "parts", ["t", "--seeds", "3"])
    wanted = ["t/1/ours/s0", "t/1/ours/s1", "t/1/ours/s2"]
    assert later.done(wanted) == {"t/1/ours/s0", "t/1/ours/s1"}
    store_b = later.wrap(ResultStore(tmp_path / "b" / "results.jsonl"))
    assert store_b.finished() >= {"t/1/ours/s0", "t/1/ours/s1"}  # run_grid skips them
    b = _record("t/1/ours/s2", "ours", 2, 1000)
    store_b.append([b])
    joined = later.imported(wanted, {b["run_id"]}) + [runs_file.compact(b)]
    cells = scoring.build_from_runs(joined, ["ours"], ["1"])
    full = scoring.build(a + [b], ["ours"], ["1"], lambda r: r["column"], lambda r: r["threshold"])
    assert cells["1"]["ours"].text() == full["1"]["ours"].text() == "0.8 ± 0.3 (2/3)"  # steps ×1000: 500, 1000, 1000
    assert [m["runs"] for m in later.summary()] == [2, 1]


def test_the_parts_sources_seed_a_fresh_cache_and_a_different_one_is_refused(tmp_path):
    cache_a, cache_b = tmp_path / "cache_a", tmp_path / "cache_b"
    (cache_a / "sources" / "d1" / "s0").mkdir(parents=True)
    (cache_a / "sources" / "d1" / "s0" / "meta.json").write_text('{"seed": 0}')
    (cache_a / "thresholds").mkdir()
    (cache_a / "thresholds" / "t1.json").write_text('{"size1": 60.0}')
    parts = Parts.open(tmp_path / "parts", ["t"])
    parts.export_caches(cache_a, {"d1", "missing"}, print)
    assert (tmp_path / "parts" / "sources" / "d1" / "s0" / "meta.json").exists()

    Parts.open(tmp_path / "parts", ["t"]).import_caches(cache_b, print)
    assert json.loads((cache_b / "thresholds" / "t1.json").read_text()) == {"size1": 60.0}
    Parts.open(tmp_path / "parts", ["t"]).import_caches(cache_b, print)  # the same contents: nothing to do

    (cache_b / "sources" / "d1" / "s0" / "meta.json").write_text('{"seed": 1}')  # another source, same name
    with pytest.raises(PartsConflict, match="differs from the parts"):
        Parts.open(tmp_path / "parts", ["t"]).import_caches(cache_b, print)

    (cache_a / "sources" / "d1" / "s0" / "meta.json").write_text('{"seed": 2}')  # phase 1 replaced a used source
    with pytest.raises(PartsConflict, match="trained again"):
        Parts.open(tmp_path / "parts", ["t"]).export_caches(cache_a, {"d1"}, print)


def test_a_sweep_without_parts_is_adopted_as_a_part(tmp_path):
    from experiments.parts import adopt

    store = ResultStore(tmp_path / "out" / "results.jsonl")
    store.append([_record("t/1/ours/s0", "ours", 0, 500)])
    (tmp_path / "cache" / "sources" / "abc" / "s0").mkdir(parents=True)
    (tmp_path / "cache" / "sources" / "abc" / "s0" / "meta.json").write_text("{}")
    parts = adopt(tmp_path / "out", tmp_path / "parts", tmp_path / "cache", "sweep t", "abc1234", log=print)
    assert (tmp_path / "parts" / "sources" / "abc" / "s0" / "meta.json").exists()
    again = Parts.open(tmp_path / "parts", ["t"])
    assert again.done(["t/1/ours/s0", "t/1/ours/s1"]) == {"t/1/ours/s0"}
    assert again.manifests[0]["commit"] == "abc1234" and parts.manifest["runs"] == 1


def test_a_run_recorded_under_another_id_of_the_same_run_joins_under_the_planned_one(tmp_path):
    """A part trained beside other methods pads its program otherwise, so its runs have other ids
    (``runkey.padding_variants``); the plan's renames map them onto the planned ids, the old one kept."""
    first = Parts.open(tmp_path / "parts", ["t"])
    first.wrap(ResultStore(tmp_path / "a" / "results.jsonl")).append([_record("t/1/random/s0/old", "random", 0, 500)])
    later = Parts.open(tmp_path / "parts", ["t"])
    wanted = ["t/1/random/s0/new"]
    assert later.done(wanted) == set()
    assert later.adopt_renames({"t/1/random/s0/old": "t/1/random/s0/new", "t/1/random/s1/gone": "x"}) == 1
    assert later.done(wanted) == set(wanted)
    (joined,) = later.imported(wanted, set())
    assert joined["run_id"] == "t/1/random/s0/new" and joined["renamed_from"] == "t/1/random/s0/old"
    assert joined["time"] == 500 and joined["success"]
