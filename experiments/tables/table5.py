"""Table 5 of the paper, left column: MuJoCo Ant, the barrier a band of the hip_1 angle, Down → Up (PAPER.md
Table 5, SPEC §6), on the MJX Ant of :mod:`envs.ant`.

The one column is the pair ``("Down", "Up")``. The source is trained from scratch on Down with the band, checked
by the class oracle (the side of zero the hip spends most steps on) and must pass the table's bar on Down
(``source_bar``: its best sampled-action evaluation ≥ 1200). Ours relaxes the band (the reference's
``HomotopyRelaxUpAnt``), then re-introduces it by its half-width (0.01, 0.1, 1 × 0.2 rad: the paper's text gives
the widths 0.002, 0.02, 0.2, the same numbers; "Ours: band") or by its weight (α 0.001, 0.01, 0.1, 1 × 1000, "Ours:
reward"). A stage may also end at a plateau or its cap (the online protocol).

**The bar is the reference's** (``ant/transfer/main_homotopy.py``; the paper writes "1100 ± 100"): every stage but
the last ends at a mean return above 1000, the last stage and success at 1200, on the mean of **sampled-action**
episodes (``eval_stochastic``). Under sampled actions the bar is not trivial for a learned policy: the control cost
alone is ≈ 4 per step at σ = 1 and ≈ 0.6 at σ = 0.4, so a policy must stand on the target side *and* shrink its
noise. :func:`standing_policy` (a PD controller holding hip_1 at ±0.4 rad, deterministic) scores ≈ 1 990 on Up
and passes it: a reference point, printed under every table with the zero-action and uniform-random policies
(``sanity_rows``), not a failure of the bar. The walking task of the 2026-12 tables (2200 on the target and the
last stage, 2000 earlier: standing plus ≈ 200 of forward reward) is the table ``ant-walk`` (:data:`WALK`).

Evaluation: 16 sampled episodes every 20 updates (40 960 env steps; the reference ran 100 sampled episodes every
5 TRPO iterations, 250 k steps); success needs the bar and more than half of the episodes in the target class
(``eieo_jax.ppo.MAJORITY``). The plateau window is 3 evaluations (123 k steps, 4.1 % of the budget); a stage's cap
is ¼ of the budget.

**The learner is PPO, not the reference's TRPO** (SPEC §6.2: 50 000-step batches, max KL 0.01, L-BFGS value fit),
with the reference's γ 0.995 and GAE λ 0.97. Settings otherwise follow the field's PPO-on-Ant practice (Brax's and
SB3's Ant configurations) scaled to a CPU: 32 envs × 64 steps per update (2 048), 8 minibatches of 256, 4 epochs,
Adam 3e-4, clip 0.2, no entropy bonus, running observation normalisation, rewards over the running std of the
discounted return (``normalize_reward``: SB3 zoo's Ant runs ``VecNormalize`` on rewards, Brax scales them),
bootstrapping at the 1000-step time limit, the reference's 64×64 tanh towers, and an initial σ of 0.135
(``init_std``, log σ = −2: rl-baselines3-zoo's ``log_std_init`` for PPO on the Bullet Ant). The reference starts at
σ = 1 and TRPO, with its 50 000-step batches, shrinks it over millions of steps; under this PPO at σ = 1 no run
from scratch reached the sampled bar within 3 M steps (0/5, ``experiments/results/ant_bar.md``), at σ = 0.135 the
first probe run reached it at 287 k. ``--init-std box`` gives back σ = 1.

Budget: 3 M steps per run and 5 seeds by default (the paper: 10 M, 10 seeds; ``--budget 10000000 --seeds 10`` is
an accelerator's job); the Down source gets 4 candidates per round × 3 M. Note the paper's counting:
``compute_iter_num.py`` multiplies iterations by 5 000 while the batch was 50 000 steps (SPEC §6.3), so its step
counts may be 10× low. Measurements of the bar and of PPO from scratch: ``experiments/results/ant_bar.md``.
"""

from __future__ import annotations

from envs.core import LEFT, RIGHT
from experiments.tables.tabledef import PairTable, StagePlan, TaskKey, auto_reward_plan, reward_plan

NAME = "ant"
TITLE = "Table 5 (Ant) — MuJoCo Ant, hip-angle band, Down → Up (steps ×1000 to reach 1200, sampled actions)"
CLASSES = ("Down", "Up")
PAIRS = (("Down", "Up"),)
METHODS = ("ours", "ours-reward", "pnn", "l2sp", "bss", "finetune", "random")
ALL_METHODS = METHODS + ("entropy", "deeper", "dropout", "ours-head", "ours-auto-reward")
SEEDS = 5
BUDGET = 3_000_000
THRESHOLD = 1200.0  # the last stage and success: the reference's main_homotopy*.py
STAGE_THRESHOLD = 1000.0  # every earlier stage, the relaxed one included (the reference's)
WALK = (2200.0, 2000.0)  # the walking task's bar (table ant-walk): standing still earns ≈ 1990
BAND_RATIOS = (0.01, 0.1, 1.0)
REWARD_WEIGHTS = (0.001, 0.01, 0.1, 1.0)
AUTO_REWARD_ROWS = 6
EVAL_EVERY = 20
EVAL_EPISODES = 16  # sampled-action episodes per evaluation (the reference: 100)
#: the policy's initial σ (log σ = −2, rl-baselines3-zoo's PPO on the Bullet Ant); at σ = 1 no run reached the bar
INIT_STD = 0.135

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
    paper_thresholds_note = ("the reference's: 1200 on the target and the last stage, 1000 on earlier stages, on "
                             "the mean of sampled-action episodes (a deterministic PD stand earns ≈ 1990)")
    column_sets = {"all": PAIRS}
    classes, env_label, example, env_name, class_code = CLASSES, "Ant", "Down-Up", "ant", _CODE
    #: the class is settled in the first steps (the band costs 1000 per step from the second step on) and 2 of 2
    #: candidates once ended Up on Down, so the Down source gets 4 candidates per round, each of which must also
    #: pass the bar on Down
    source_budget_factor, source_candidates, source_bar = 1, 4, THRESHOLD
    curve_ylim, stage_ylim, curves_per_row = (-3000.0, 3000.0), (-3000.0, 3000.0), 4
    ppo_options = {"n_envs": 32, "n_steps": 64, "n_minibatches": 8, "n_epochs": 4, "eval_episodes": EVAL_EPISODES,
                   "eval_every": EVAL_EVERY, "normalize_obs": True, "bootstrap_truncation": True,
                   "normalize_reward": True, "eval_stochastic": True, "init_std": INIT_STD}
    hp = {"learning_rate": 3e-4, "ent_coef": 0.0, "gamma": 0.995, "gae_lambda": 0.97}
    sanity_rows = True  # zero-action and uniform-random policies by the table's rule, under the table
    quick_budget = 32 * 64 * EVAL_EVERY * 2
    merge_groups = True  # one compile per architecture: each MJX Ant program takes minutes to compile here
    stage_rule = {"relax_gate": "left", "plateau_window": 3}

    def sanity_policies(self, env, column):
        return {"stand": standing_policy(env, HOMOTOPY_SIGN[column[1]])}

    def reference_steps(self, n_stages: int) -> list[int]:
        raise ValueError("the Ant reference ran every stage until its threshold (no fixed steps per stage); "
                         "use --protocol online or threshold")

    #: (the last stage and success, every earlier stage)
    bar = (THRESHOLD, STAGE_THRESHOLD)

    def paper_threshold(self, key):
        return self.bar[0] if key.role == "target" else self.bar[1]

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


class Table5AntWalk(Table5Ant):
    """The walking task: the Ant table with the bar 2200 on the target and the last stage, 2000 on earlier stages
    (standing still earns ≈ 1990, so the policy must also move ≈ 10 m forward in the 50 s episode), and the source
    checked by its class only."""

    name = "ant-walk"
    title = "Table 5 (Ant, walking) — MuJoCo Ant, hip-angle band, Down → Up (steps ×1000 to reach 2200)"
    paper_thresholds_note = ("not the paper's: 2200 on the target and the last stage, 2000 on earlier stages (a PD "
                             "stand earns ≈ 1990; the reference's bar is 1200 / 1000, table ant)")
    bar, source_bar = WALK, None


TABLE = Table5Ant()
WALK_TABLE = Table5AntWalk()
