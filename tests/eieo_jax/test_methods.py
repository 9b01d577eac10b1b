"""Methods as data: the program grouping the sweep and ``eieo_jax.transfer`` share (``program_of``), and the
descriptive fields (label, letter, colour) the tables and figures read."""

import dataclasses

import eieo_jax as ej

BASE = ej.PPOConfig(total_steps=1024, with_bss=False)


def test_methods_share_a_program_by_architecture_loss_set_and_curriculum():
    names = {m: ej.program_of(ej.METHODS[m], BASE, 4)[0] for m in ej.METHODS}
    assert {names[m] for m in ("finetune", "l2sp", "entropy", "random")} == {"mlp"}
    assert names["bss"] == "bss" and names["pnn"] == "pnn" and names["deeper"] == "deeper"
    assert {names[m] for m in ("ours", "ours-reward", "ours-head")} == {"mlp-curriculum"}
    _, curriculum = ej.program_of(ej.METHODS["ours"], BASE, 4)
    assert curriculum == dataclasses.replace(BASE, n_stages=4) and not curriculum.with_bss
    assert ej.program_of(ej.METHODS["finetune"], BASE, 4)[1] is BASE  # no curriculum: one evaluation row
    assert ej.program_of(ej.METHODS["bss"], BASE, 4)[1].with_bss
    _, merged = ej.program_of(ej.METHODS["finetune"], BASE, 4, merge=True)
    assert merged == dataclasses.replace(BASE, with_bss=True, n_stages=4)
    assert ej.program_of(ej.METHODS["pnn"], BASE, 4, merge=True)[0] == "pnn"  # another architecture: its own


def test_every_method_has_a_label_and_the_baselines_their_letters():
    assert all(m.label for m in ej.METHODS.values())
    letters = {n: m.letter for n, m in ej.METHODS.items() if m.letter}
    assert "".join(letters.values()) == "plbf" and list(letters) == ["pnn", "l2sp", "bss", "finetune"]
    assert ej.Method("mine").label == "mine" and ej.Method("mine", label="Mine").label == "Mine"
