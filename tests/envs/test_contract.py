"""The environment contract (``envs.core``), checked the same way for every registered env: jit, shapes and
dtypes, auto-reset, oracles, determinism, and one compiled program for a batch of mixed barrier parameters.

Each env compiles one program here (a vmapped auto-reset rollout plus both oracles), shared by every check."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.core import AutoReset, Environment, Trajectory

STEPS = 40
BATCH = 4
#: small static options where they keep the compile short and still reach a time limit within STEPS
OPTIONS = {"nav1": dict(max_steps=30), "nav2": dict(max_steps=30), "toy": dict(max_steps=30),
           "lunar": dict(max_steps=30), "ant": dict(max_steps=30), "feeding": dict(max_steps=30)}


def _gymnax_pendulum():
    import gymnax

    inner, params = gymnax.make("Pendulum-v1")
    # the pole's tip (sin θ, cos θ); a band of sin θ as the barrier; the class is the side at the upper half
    return envs.from_gymnax(inner, params, feature=lambda s: jnp.stack([jnp.sin(s.theta), jnp.cos(s.theta)]),
                            region=envs.regions.band(0, 0.2, 0.6), penalty=5.0, max_steps=30,
                            classes=envs.regions.SideAtCrossing(along=1, at=0.0, side=0))


def _brax_inverted_pendulum():
    import brax.envs

    inner = brax.envs.get_environment("inverted_pendulum", backend="mjx")
    # q = (cart x, pole angle): a band of the cart's track; the class is the cart's side when the pole tips 0.1
    return envs.from_brax(inner, feature=lambda s: s.pipeline_state.q, region=envs.regions.band(0, 0.1, 0.4),
                          penalty=5.0, max_steps=30, classes=envs.regions.SideAtCrossing(along=1, at=0.1, side=0))


def _playground_cartpole():
    from mujoco_playground import registry

    # MuJoCo Playground's DM Control cartpole (an MjxEnv: Brax's reset/step/State API, the MJX state in
    # ``state.data``); impl "jax": the pure-JAX MJX pipeline (with warp-lang installed Playground would pick
    # MuJoCo Warp, whose kernels compile for minutes on a CPU). qpos = (cart x, pole angle), as the Brax case
    inner = registry.load("CartpoleBalance", config_overrides={"impl": "jax"})
    return envs.from_brax(inner, feature=lambda s: s.data.qpos, region=envs.regions.band(0, 0.1, 0.4),
                          penalty=5.0, max_steps=30, classes=envs.regions.SideAtCrossing(along=1, at=0.1, side=0))


#: adapted envs (envs.adapters) checked by the same contract
ADAPTED = {"gymnax:Pendulum-v1": _gymnax_pendulum, "brax:inverted_pendulum": _brax_inverted_pendulum,
           "playground:CartpoleBalance": _playground_cartpole}
#: adapted envs whose package is an optional extra (``pip install -e '.[playground]'``), checked by ``make
#: test-slow`` where it is installed (its first compile takes minutes on 2 cores)
OPTIONAL = {"playground:CartpoleBalance": "mujoco_playground"}


def _make(name):
    return ADAPTED[name]() if name in ADAPTED else envs.make(name, **OPTIONS.get(name, {}))


def _mixed_params(env):
    """BATCH params differing in every barrier parameter (α, mask, scale) and stacked for vmap."""
    base = env.default_params()
    barrier = env.barrier(base)
    rows = []
    for i in range(BATCH):
        mask = np.ones(barrier.mask.shape, bool)
        mask[: i % (mask.shape[0] + 1)] = False
        scale_field = "barrier_scale" if hasattr(base, "barrier_scale") else "barrier_size"
        rows.append(base.replace(barrier_alpha=jnp.asarray(0.25 * (i + 1), barrier.alpha.dtype),
                                 barrier_mask=jnp.asarray(mask),
                                 **{scale_field: (barrier.scale * (0.5 + 0.25 * i)).astype(barrier.scale.dtype)}))
    return jax.tree.map(lambda *x: jnp.stack(x), *rows)


def _param(name):
    if name not in OPTIONAL:
        return name
    import importlib.util

    missing = importlib.util.find_spec(OPTIONAL[name]) is None
    return pytest.param(name, marks=[pytest.mark.slow, pytest.mark.skipif(
        missing, reason=f"{OPTIONAL[name]} is not installed (pip install -e '.[playground]')")])


@pytest.fixture(scope="module", params=[_param(n) for n in sorted(envs.REGISTRY) + sorted(ADAPTED)])
def case(request):
    env = _make(request.param)
    wrapped = AutoReset(env)
    space = env.action_space

    def rollout(key, params):
        reset_key, act_key = jax.random.split(key)
        state = env.reset(reset_key, params)

        def body(state, k):
            action = space.sample(k, state.obs.dtype)
            nxt = wrapped.step(state, action, params)
            return nxt, (nxt.obs, nxt.final_obs, nxt.reward, nxt.done, nxt.truncated, env.feature(nxt),
                         nxt.metrics.homotopy_class, nxt.metrics.collided)

        _, out = jax.lax.scan(body, state, jax.random.split(act_key, STEPS))
        obs, final_obs, reward, done, truncated, feature, cls, collided = out
        # oracles on the first episode up to the step before it ends: at the step that ends it the wrapper has
        # already reset the state, so its feature is the next episode's first
        first_done = jnp.argmax(done)
        valid = jnp.arange(STEPS) < first_done
        traj = Trajectory(feature=feature, valid=valid)
        return dict(first_obs=state.obs, obs=obs, final_obs=final_obs, reward=reward, done=done,
                    truncated=truncated, feature=feature, cls=cls, collided=collided,
                    collides=env.trajectory_collides(traj, params), oracle_class=env.homotopy_class(traj, params),
                    first_done=first_done)

    program = jax.jit(jax.vmap(rollout))
    keys = jax.random.split(jax.random.key(0), BATCH)
    params = _mixed_params(env)
    out = jax.device_get(program(keys, params))
    return dict(name=request.param, env=env, program=program, keys=keys, params=params, out=out)


def test_shapes_and_dtypes(case):
    env, out = case["env"], case["out"]
    chex.assert_shape(out["first_obs"], (BATCH, env.obs_size))
    chex.assert_shape([out["obs"], out["final_obs"]], (BATCH, STEPS, env.obs_size))
    chex.assert_shape([out["reward"], out["done"]], (BATCH, STEPS))
    chex.assert_shape(out["feature"], (BATCH, STEPS, env.feature_size))
    chex.assert_shape(out["cls"], (BATCH, STEPS, env.n_barriers))
    chex.assert_shape(out["oracle_class"], (BATCH, env.n_barriers))
    chex.assert_shape(out["collides"], (BATCH,))
    chex.assert_type([out["done"], out["collided"], out["collides"]], bool)
    chex.assert_type([out["cls"], out["oracle_class"]], jnp.int32)
    assert np.all(np.isfinite(out["obs"])) and np.all(np.isfinite(out["reward"]))
    assert set(np.unique(out["cls"])) <= set(env.class_names)
    assert env.barrier(env.default_params()).mask.shape == (env.n_cells,)


def test_auto_reset_restarts_finished_episodes(case):
    env, out = case["env"], case["out"]
    assert out["done"].any(axis=1).all(), "every env must finish an episode within the test's steps"
    for b in range(BATCH):
        t = int(out["first_done"][b])
        # the step that finished reports where it ended; the next observation is a fresh episode's
        assert not np.allclose(out["obs"][b, t], out["final_obs"][b, t]) or env.obs_size == 0
        steps_after = np.nonzero(~out["done"][b, t + 1:])[0]
        assert t + 1 >= STEPS or steps_after.size > 0


def test_oracles_agree_with_the_step_metrics(case):
    out = case["out"]
    for b in range(BATCH):
        t = int(out["first_done"][b])
        before = out["cls"][b, t - 1] if t else np.zeros_like(out["oracle_class"][b])
        np.testing.assert_array_equal(out["oracle_class"][b], before)
        # envs with the core's per-feature collision oracle: it agrees with the per-step metric (the navigation
        # envs test a swept segment between poses instead; their own tests cover it)
        if type(case["env"]).trajectory_collides is Environment.trajectory_collides:
            assert bool(out["collides"][b]) == bool(out["collided"][b, :t].any())


def test_deterministic_given_the_key(case):
    again = jax.device_get(case["program"](case["keys"], case["params"]))
    chex.assert_trees_all_equal(again, case["out"])


def test_one_compilation_for_mixed_barrier_parameters(case):
    program = case["program"]
    other = jax.tree.map(lambda x: x[::-1], case["params"])  # different values, same shapes
    before = program._cache_size()
    jax.block_until_ready(program(case["keys"], other))
    assert program._cache_size() == before
