"""The adapters (``envs.adapters``) and barrier regions (``envs.regions``): cell membership and scaling, the class
rule, the penalty charged only in active cells at weight α, time limits, action spaces, and clear errors. The
contract test (``test_contract.py``) checks a stock gymnax and a Brax env through the adapters as it checks ours."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import regions
from envs.core import LEFT, NOT_REACHED, RIGHT, THROUGH, Trajectory
from tests.envs.walk_env import Walk, WalkParams


def _walk(**kw):
    return envs.from_gymnax(Walk(), feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8), penalty=3.0,
                            classes=regions.SideAtCrossing(along=1, at=2.0, side=0), **kw)


def test_regions_hold_the_points_inside_and_scale_about_their_centres():
    f = jnp.array([0.5, 2.0])
    assert regions.ball([0.0, 2.0], 0.8).hits(f, 1.0).tolist() == [True]
    assert regions.ball([0.0, 2.0], 0.8).hits(f, 0.5).tolist() == [False]  # radius 0.4
    assert regions.box([-1.0, 1.5], [1.0, 2.5]).hits(f, 1.0).tolist() == [True]
    assert regions.box([-1.0, 1.5], [1.0, 2.5]).hits(f, 0.4).tolist() == [False]  # half-width 0.4
    assert regions.band(0, [0.0, 1.0], [0.6, 2.0]).hits(f, 1.0).tolist() == [True, False]  # two cells
    assert regions.half_space([0.0, 1.0], 3.0).hits(f, 1.0).tolist() == [False]
    assert regions.half_space([0.0, 1.0], 3.0).hits(jnp.array([9.0, 3.0]), 0.1).tolist() == [True]
    np.testing.assert_allclose(regions.band(1, 1.0, 3.0).centers(), [[2.0]])


def test_bad_regions_are_clear_errors():
    with pytest.raises(ValueError, match="lo < hi"):
        regions.box([1.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="lo < hi"):
        regions.band(0, 1.0, 1.0)
    env = _walk()
    with pytest.raises(ValueError, match="'region' must have the default's type and shapes"):
        env.make_params(region=regions.box([-1.0, 1.0], [1.0, 3.0]))  # a box where the env has a ball
    with pytest.raises(ValueError, match="'region' must have the default's type and shapes"):
        env.make_params(region=regions.ball([[0.0, 2.0], [1.0, 2.0]], [0.5, 0.5]))  # two cells where it has one
    with pytest.raises(ValueError, match="unknown parameter"):
        env.make_params(barrier_radius=1.0)


def test_side_at_crossing_names_the_side_once_the_line_is_passed():
    rule = regions.SideAtCrossing(along=1, at=2.0, side=0)
    cls = jnp.array([NOT_REACHED])
    assert int(rule.update(cls, jnp.array([-1.0, 1.9]), jnp.array([False]))[0]) == NOT_REACHED
    assert int(rule.update(cls, jnp.array([-1.0, 2.1]), jnp.array([False]))[0]) == LEFT
    assert int(rule.update(cls, jnp.array([1.0, 2.1]), jnp.array([False]))[0]) == RIGHT
    assert int(rule.update(cls, jnp.array([0.0, 2.1]), jnp.array([True]))[0]) == THROUGH
    assert int(rule.update(jnp.array([LEFT]), jnp.array([1.0, 3.0]), jnp.array([False]))[0]) == LEFT  # kept


def test_the_penalty_is_alpha_times_m_in_active_cells_only():
    env = _walk()
    state = env.reset(jax.random.key(0), env.default_params())
    inside = state.replace(env_state=state.env_state.replace(inner=state.env_state.inner.replace(
        pos=jnp.array([0.0, 1.9]))))
    action = jnp.array([0.0, 0.4])  # to (0, 2): inside the disc
    base = float(env.step(inside, action, env.make_params(barrier_alpha=0.0)).reward)
    full = env.step(inside, action, env.make_params(barrier_alpha=0.5))
    assert float(full.reward) == pytest.approx(base - 0.5 * 3.0) and bool(full.metrics.collided)
    off = env.step(inside, action, env.make_params(barrier_mask=[False]))
    assert float(off.reward) == pytest.approx(base) and not bool(off.metrics.collided)
    assert int(full.metrics.homotopy_class[0]) == THROUGH


def test_time_limit_truncates_and_the_wrapped_env_terminates():
    env = _walk(max_steps=3)
    params = env.default_params()
    state = env.reset(jax.random.key(1), params)
    for _ in range(3):
        state = env.step(state, jnp.zeros(2), params)
    assert bool(state.truncated) and not bool(state.terminated)
    state = env.reset(jax.random.key(1), params)
    state = state.replace(env_state=state.env_state.replace(inner=state.env_state.inner.replace(
        pos=jnp.array([0.0, 3.9]))))
    state = env.step(state, jnp.array([0.0, 1.0]), params)
    assert bool(state.terminated) and not bool(state.truncated)


def test_homotopy_oracle_runs_the_rule_over_a_trajectory():
    env = _walk()
    params = env.default_params()
    feature = jnp.array([[1.0, 1.0], [1.2, 2.2], [-1.0, 3.0]])
    assert env.homotopy_class(Trajectory(feature=feature, valid=jnp.ones(3, bool)), params).tolist() == [RIGHT]
    assert env.homotopy_class(Trajectory(feature=feature, valid=jnp.array([True, False, False])),
                              params).tolist() == [NOT_REACHED]
    through = jnp.array([[0.0, 1.0], [0.0, 2.1]])
    assert env.homotopy_class(Trajectory(feature=through, valid=jnp.ones(2, bool)), params).tolist() == [THROUGH]
    assert env.homotopy_class(Trajectory(feature=through, valid=jnp.ones(2, bool)), params,
                              mask=jnp.array([False])).tolist() == [RIGHT]  # x = 0 is not below the split


def test_the_wrapped_params_and_the_region_are_traced():
    env = _walk()
    step = jax.jit(env.step)
    state = env.reset(jax.random.key(0), env.default_params())
    state = state.replace(env_state=state.env_state.replace(inner=state.env_state.inner.replace(
        pos=jnp.array([0.5, 1.0]))))
    a = step(state, jnp.zeros(2), env.make_params(inner=WalkParams(side=1.0)))
    b = step(state, jnp.zeros(2), env.make_params(inner=WalkParams(side=-1.0), region=regions.ball([0.5, 1.0], 0.2),
                                                  barrier_scale=2.0))
    assert step._cache_size() == 1
    assert float(a.reward) == pytest.approx(0.05) and not bool(a.metrics.collided)
    assert float(b.reward) == pytest.approx(-0.05 - 3.0) and bool(b.metrics.collided)


def test_action_spaces_follow_the_wrapped_env():
    import gymnax

    cartpole, params = gymnax.make("CartPole-v1")
    env = envs.from_gymnax(cartpole, params, feature=lambda s: jnp.stack([s.x, s.theta]),
                           region=regions.band(0, 0.5, 1.0), classes=regions.SideAtCrossing(along=1, at=0.1))
    assert env.action_space == envs.Discrete(2) and env.obs_size == 4 and env.max_steps == 500
    state = env.step(env.reset(jax.random.key(0), env.default_params()), jnp.asarray(1), env.default_params())
    assert state.obs.shape == (4,)
    with pytest.raises(ValueError, match="max_steps"):
        envs.from_gymnax(Walk(), WalkParams(), feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8),
                         classes=regions.SideAtCrossing(along=1, at=2.0), max_steps=-1)
