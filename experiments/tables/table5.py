"""Table 5 of the paper, left column: MuJoCo Ant, the barrier a band of the hip_1 angle, Down → Up (PAPER.md
Table 5, SPEC §6), on the MJX Ant of :mod:`envs.ant`.

The one column is the pair ``("Down", "Up")``. The source is trained from scratch on Down with the band and checked
by the class oracle (the side of zero the hip spends most steps on). Ours relaxes the band (the reference's
``HomotopyRelaxUpAnt``), then re-introduces it by its half-width (0.01, 0.1, 1 × 0.2 rad: the paper's text gives
the widths 0.002, 0.02, 0.2, the same numbers; "Ours: band") or by its weight (α 0.001, 0.01, 0.1, 1 × 1000, "Ours:
reward"). Every stage but the last ends at an evaluation above 2000, the last at 2200; the code's implied levels
were 1000 and 1200 (the paper quotes none). A stage may also end at a plateau or its cap (the online protocol).

**The bar.** 1200 needs no walking: the alive bonus and the homotopy term pay +1 each per step, so an ant that
stands with hip_1 on the target side earns ≈ 2 per step. :func:`standing_policy` (a PD controller holding the pose
with hip_1 at +0.4 rad) scores 1 987–1 990 on the Up task (4 episodes, 1000 steps each, class Up); the zero action
−349 844 (it sits in the band: −1000 per step) and uniform-random actions −6 890 (8 episodes). The bar is therefore
the standing return plus ≈ 200 of forward reward (10 m in the 50 s episode): **2200**, and 2000 for the earlier
stages (the reference's 1200 − 1000 gap kept). Every sweep prints the three policies' scores under the table.
At this CPU budget nothing reaches it: PPO from scratch on Up (491 k steps, 3 seeds,
``experiments/results/ant_bar.md``) peaks at 668–1 517 in a deterministic evaluation and ends at −1 250 … −1 960
(−2 170 … −1 690 with sampled actions, the evaluation this table uses), so the Ant column needs the paper's 10 M
steps (an accelerator) before it can say anything about transfer.

**The learner is PPO, not the reference's TRPO** (SPEC §6.2: 50 000-step batches, max KL 0.01, L-BFGS value fit).
Settings follow the field's PPO-on-Ant practice (Brax's and SB3's Ant configurations) scaled to a CPU: 32 envs ×
64 steps per update (2 048), 8 minibatches of 256, 4 epochs, Adam 3e-4, clip 0.2, no entropy bonus, running
observation normalisation, rewards over the running std of the discounted return (``normalize_reward``, the
field's setting for this reward: SB3 zoo's Ant runs ``VecNormalize`` on rewards, Brax scales them; the value clip
of 0.2 then acts on returns of order 1, not thousands), bootstrapping at the 1000-step time limit, the reference's
64×64 tanh towers; γ 0.99 and GAE λ 0.95 by default, the reference's γ 0.995 / λ 0.97 with ``--hp gamma=0.995
gae_lambda=0.97``. Evaluation: the reference's kind, **sampled actions** (``eval_stochastic``), 8 episodes every
10 updates (20 480 steps); the reference ran 100 sampled episodes every 5 iterations (250 k steps), which here would
cost 5× the training between evaluations.

Budget: the paper's is 10 M steps per run, 10 seeds (``--budget 10000000 --seeds 10``: an accelerator's job).
The CPU defaults (``SEEDS`` 3, ``BUDGET`` 500 k) were sized from ``experiments.bench.ppo --env ant --runs 4
--steps 40960`` (4.6 k training env steps/s here with the old 4-iteration solver; 12.9 k with the current one, 2
host devices): 21 runs × 500 k + 4 source candidates × 1 M. That benchmark also checked the reference's threshold:
2 of 4 (3 of 4 with the current solver) from-scratch runs passed 1200 within 41 k steps, by standing (see the bar
above). Note the paper's counting: ``compute_iter_num.py`` multiplies iterations by
5 000 while the batch was 50 000 steps (SPEC §6.3), so its step counts may be 10× low.
"""

from __future__ import annotations

from envs.core import LEFT, RIGHT
from experiments.tables.tabledef import PairTable, StagePlan, TaskKey, auto_reward_plan, reward_plan

NAME = "ant"
TITLE = "Table 5 (Ant) — MuJoCo Ant, hip-angle band, Down → Up (steps ×1000 to reach 2200)"
CLASSES = ("Down", "Up")
PAIRS = (("Down", "Up"),)
METHODS = ("ours", "ours-reward", "pnn", "l2sp", "bss", "finetune", "random")
ALL_METHODS = METHODS + ("entropy", "deeper", "dropout", "ours-head", "ours-auto-reward")
SEEDS = 3
BUDGET = 500_000
THRESHOLD = 2200.0  # the last stage and success: standing still earns ≈ 1990 (see the module docstring)
STAGE_THRESHOLD = 2000.0  # every earlier stage, the relaxed one included
REFERENCE_THRESHOLDS = (1200.0, 1000.0)  # the reference's main_homotopy*.py (last stage, earlier stages)
BAND_RATIOS = (0.01, 0.1, 1.0)
REWARD_WEIGHTS = (0.001, 0.01, 0.1, 1.0)
AUTO_REWARD_ROWS = 6
EVAL_EVERY = 10
EVAL_EPISODES = 8  # sampled-action episodes per evaluation (the reference: 100)

#: the paper's Table 5, Ant column (thousands of steps; None = "> 10000"); it has one "Ours" row
PAPER = {
    "ours": {("Down", "Up"): (1420.0, 268.8)},
    "pnn": {("Down", "Up"): None},
    "l2sp": {("Down", "Up"): None},
    "bss": {("Down", "Up"): None},
    "finetune": {("Down", "Up"): (2058.5, 535.2)},
    "random": {("Down", "Up"): (2290.4, 585.8)},
}
PAPER_LETTERS = {("ours", ("Down", "Up")): "plbf"}
_CODE = {"Down": LEFT, "Up": RIGHT}
HOMOTOPY_SIGN = {"Down": -1.0, "Up": 1.0}
STAND_HIP = 0.4  # rad: hip_1 held twice the band's half-width on the target side


def standing_policy(env, side: float, kp: float = 2.0, kd: float = 0.1):
    """``policy(obs, key)``: a PD controller that holds the Ant still with hip_1 at ``side · STAND_HIP`` (out of
    the band, on the target side), the other hips at 0 and the ankles mid-range: the policy that earns the alive
    and homotopy terms (≈ 2 per step) without walking, which the table's bar must not pass. Reads the joint angles
    ``obs[5:13]`` and velocities ``obs[19:27]`` (qpos order hip_1, ankle_1, …, hip_4, ankle_4) and maps them to
    the actuators' order (:data:`envs.ant.MOTORS`)."""
    import jax.numpy as jnp

    from envs.ant import LEGS, MOTORS

    joints = [f"{kind}_{i}" for i in range(1, len(LEGS) + 1) for kind in ("hip", "ankle")]
    ankle_mid = [sum(leg[3]) / 2 * jnp.pi / 180 for leg in LEGS]
    target = jnp.asarray([v for i in range(len(LEGS)) for v in ((side * STAND_HIP if i == 0 else 0.0),
                                                                  ankle_mid[i])])
    order = jnp.asarray([joints.index(m) for m in MOTORS])

    def policy(obs, key):
        q, qd = obs[5:13], obs[19:27]
        torque = kp * (target.astype(obs.dtype) - q) - kd * qd
        return jnp.clip(torque[order], -1.0, 1.0)

    del env
    return policy


class Table5Ant(PairTable):
    """Table 5's Ant column for the sweep."""

    name, title, methods, all_methods = NAME, TITLE, METHODS, ALL_METHODS
    columns, seeds, budget, margin, calibrate = PAIRS, SEEDS, BUDGET, 0.0, False
    paper, paper_letters = PAPER, PAPER_LETTERS
    paper_thresholds_note = ("2200 on the target and the last stage, 2000 on earlier stages (standing still earns "
                             "≈ 1990; the code's rule was 1200 / 1000)")
    column_sets = {"all": PAIRS}
    classes, env_label, example, env_name, class_code = CLASSES, "Ant", "Down-Up", "ant", _CODE
    #: 2 candidates × 500 k both ended Up on the Down task (the class is settled in the first steps: the band
    #: costs 1000 per step from the second step on), so the Down source gets 4 candidates × 1 M
    source_budget_factor, source_candidates = 2, 4
    curve_ylim, stage_ylim, curves_per_row = (-3000.0, 3000.0), (-3000.0, 3000.0), 4
    ppo_options = {"n_envs": 32, "n_steps": 64, "n_minibatches": 8, "n_epochs": 4, "eval_episodes": EVAL_EPISODES,
                   "eval_every": EVAL_EVERY, "normalize_obs": True, "bootstrap_truncation": True,
                   "normalize_reward": True, "eval_stochastic": True}
    hp = {"learning_rate": 3e-4, "ent_coef": 0.0, "gamma": 0.99, "gae_lambda": 0.95}
    sanity_rows = True  # zero-action and uniform-random policies by the table's rule, under the table
    quick_budget = 32 * 64 * EVAL_EVERY * 2
    merge_groups = True  # one compile per architecture: each MJX Ant program takes minutes to compile here
    stage_rule = {"relax_gate": "left", "plateau_window": 5}

    def sanity_policies(self, env, column):
        return {"stand": standing_policy(env, HOMOTOPY_SIGN[column[1]])}

    def reference_steps(self, n_stages: int) -> list[int]:
        raise ValueError("the Ant reference ran every stage until its threshold (no fixed steps per stage); "
                         "use --protocol online or threshold")

    def paper_threshold(self, key):
        return THRESHOLD if key.role == "target" else STAGE_THRESHOLD

    def plan(self, column, kind, budget):
        tgt = column[1]
        if kind == "paper":  # the band's widths
            names = ((TaskKey("relaxed", tgt).name,) + (TaskKey("stage", tgt).name,) * (len(BAND_RATIOS) - 1)
                     + (tgt,))
            return StagePlan("scale", BAND_RATIOS, "barrier_scale", names, len(BAND_RATIOS) + 1)
        if kind == "reward":
            return reward_plan(tgt, REWARD_WEIGHTS)
        if kind == "auto-reward":
            return auto_reward_plan(tgt, AUTO_REWARD_ROWS, budget)
        raise ValueError(f"the Ant table has no {kind!r} schedule")


TABLE = Table5Ant()
