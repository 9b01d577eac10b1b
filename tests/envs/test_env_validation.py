"""Bad inputs to the env constructors (``make_params``, the regions and class rules, the adapters, the action
spaces) raise ``TypeError``/``ValueError`` at construction, naming the argument and what is allowed: nothing is
clamped (JAX clamps an out-of-range index), broadcast or truncated into a silently wrong class. One or two cases
per class of mistake; traced values pass unchecked."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnax.environments import spaces

import envs
from envs import regions, validate
from tests.envs.walk_env import Walk, WalkParams


def _walk(**kw):
    args = dict(feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8), penalty=3.0,
                classes=regions.SideAtCrossing(along=1, at=2.0, side=0))
    return envs.from_gymnax(Walk(), **{**args, **kw})


# ---- indices and dimensions against the feature, checked once on a reset state ------------------------------


def test_out_of_range_indices_of_the_class_rule_and_the_region_are_refused():
    with pytest.raises(ValueError, match=r"SideAtCrossing.along = 5 is out of range for the feature of size 2"):
        _walk(classes=regions.SideAtCrossing(along=5, at=2.0))
    with pytest.raises(ValueError, match=r"SideAtCrossing.side = 2 is out of range"):
        _walk(classes=regions.SideAtCrossing(along=1, at=2.0, side=2))
    with pytest.raises(ValueError, match=r"band index = 7 is out of range for the feature of size 2 \(f\[2\]"):
        _walk(region=regions.band(7, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"SideAtCrossing.along \(a feature index\) must be an integer >= 0"):
        regions.SideAtCrossing(along=-1, at=2.0)
    with pytest.raises(TypeError, match="band index must be an integer, got 2.5"):
        regions.band(2.5, 0.0, 1.0)


def test_a_feature_that_is_not_a_vector_is_refused_naming_the_expected_shape():
    with pytest.raises(ValueError, match=r"feature must return f\[D\].*got shape \(\)"):
        _walk(feature=lambda s: s.pos[0])  # a scalar
    with pytest.raises(ValueError, match=r"feature must return f\[D\].*got shape \(2, 2\)"):
        _walk(feature=lambda s: jnp.stack([s.pos, s.pos]))
    with pytest.raises(ValueError, match="feature.*failed on the wrapped env's reset state"):
        _walk(feature=lambda s: s.velocity)


def test_a_region_of_another_dimension_is_refused_at_construction_not_at_step_time():
    with pytest.raises(ValueError, match=r"Ball.center has 3 coordinates per cell but the feature is f\[2\]"):
        _walk(region=regions.ball([0.0, 0.0, 0.0], 1.0))
    with pytest.raises(ValueError, match=r"Box.lo has 1 coordinates per cell but the feature is f\[2\]"):
        _walk(region=regions.box([0.0], [1.0]))
    with pytest.raises(ValueError, match="'region' must have the default's type and shapes"):
        _walk().make_params(region=regions.ball([0.0, 0.0, 0.0], 1.0))
    with pytest.raises(TypeError, match="region must be a region of envs.regions"):
        _walk(region=None)
    with pytest.raises(TypeError, match="classes must be a class rule"):
        _walk(classes=None)


# ---- values: types, finiteness, ranges --------------------------------------------------------------------------


def test_region_values_are_finite_positive_and_of_one_cell_count():
    with pytest.raises(ValueError, match=r"ball center must be finite in every entry, got \[nan, 0.0\]"):
        regions.ball([np.nan, 0.0], 1.0)
    with pytest.raises(ValueError, match=r"Ball.radius must be > 0 in every entry, got \[-1.0\]"):
        regions.ball([0.0, 0.0], -1.0)
    with pytest.raises(ValueError, match="same number of cells"):
        regions.ball([0.0, 1.0], [0.3, 0.4])  # one centre, two radii
    with pytest.raises(TypeError, match="band lo must be numeric"):
        regions.band(0, "0", 1.0)
    with pytest.raises(ValueError, match="non-zero normal"):
        regions.half_space([0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="Ball.radius must be > 0"):  # a hand-built region, checked by the adapter
        _walk(region=regions.Ball(center=jnp.zeros((1, 2)), radius=jnp.zeros(1)))


def test_class_rule_values_are_checked():
    with pytest.raises(ValueError, match="SideAtCrossing.at must be a finite number, got nan"):
        regions.SideAtCrossing(along=0, at=float("nan"))
    with pytest.raises(ValueError, match=r"SideAtCrossing.direction must be one of \[-1, 1\], got 2"):
        regions.SideAtCrossing(along=0, at=1.0, direction=2)
    with pytest.raises(ValueError, match="SideAtCrossing.names must be two different names"):
        regions.SideAtCrossing(along=0, at=1.0, names=("up", "up"))


def test_make_params_refuses_strings_nan_and_out_of_range_values_by_name():
    nav = envs.Navigation1()
    with pytest.raises(TypeError, match="parameter 'barrier_size' must be numeric.*got '7'"):
        nav.make_params(barrier_size="7")
    with pytest.raises(ValueError, match="parameter 'barrier_alpha' must be finite"):
        nav.make_params(barrier_alpha=float("nan"))
    with pytest.raises(ValueError, match="parameter 'barrier_alpha' must be >= 0"):
        nav.make_params(barrier_alpha=-1.0)
    env = _walk()
    with pytest.raises(ValueError, match="parameter 'barrier_penalty' must be finite"):
        env.make_params(barrier_penalty=float("nan"))
    with pytest.raises(ValueError, match="parameter 'barrier_penalty' must be >= 0"):
        env.make_params(barrier_penalty=-2.0)
    with pytest.raises(ValueError, match="parameter 'barrier_scale' must be > 0"):
        env.make_params(barrier_scale=0.0)
    with pytest.raises(ValueError, match="ball center must be finite"):
        env.make_params(region=regions.ball([np.nan, 2.0], 0.8))


def test_adapter_arguments_are_checked():
    with pytest.raises(ValueError, match="penalty must be a finite number >= 0, got nan"):
        _walk(penalty=float("nan"))
    with pytest.raises(TypeError, match="max_steps must be an integer, got 2.5"):
        _walk(max_steps=2.5)
    with pytest.raises(ValueError, match=r"neighbors must be bool\[1, 1\]"):
        _walk(neighbors=np.zeros((2, 2), bool))
    with pytest.raises(TypeError, match="Box.size must be an integer"):
        envs.Box(-1.0, 1.0, 2.5)
    with pytest.raises(ValueError, match="Discrete.n"):
        envs.Discrete(1)


def test_traced_values_pass_unchecked():
    env = _walk()
    alpha = jax.jit(lambda a: env.make_params(barrier_alpha=a).barrier_alpha)(0.25)
    assert float(alpha) == 0.25
    balls = jax.vmap(lambda c: regions.ball(c, 0.5))(jnp.array([[0.0, 1.0], [1.0, 2.0]]))
    assert balls.center.shape == (2, 1, 2)
    assert validate.traced(jnp.zeros(2)) is False


# ---- action spaces with per-component bounds -------------------------------------------------------------------


class _Boxy(Walk):
    """Walk with a per-component action box: x in [-1, 1], y in [0, 2]."""

    def action_space(self, params=None):
        return spaces.Box(jnp.array([-1.0, 0.0]), jnp.array([1.0, 2.0]), (2,))


class _Unbounded(Walk):
    def action_space(self, params=None):
        return spaces.Box(jnp.array([-1.0, -jnp.inf]), jnp.array([1.0, jnp.inf]), (2,))


def test_per_component_bounds_are_mapped_from_the_unit_box():
    env = envs.from_gymnax(_Boxy(), feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8),
                           classes=regions.SideAtCrossing(along=1, at=2.0))
    assert env.action_space == envs.Box(-1.0, 1.0, 2)
    params = env.default_params()
    state = env.reset(jax.random.key(0), params)
    start = np.asarray(state.env_state.inner.pos)
    moved = env.step(state, jnp.array([1.0, -1.0]), params)  # the wrapped env's (1, 0): x + 0.25, y unchanged
    np.testing.assert_allclose(np.asarray(moved.env_state.inner.pos) - start, [0.25, 0.0], atol=1e-6)
    with pytest.raises(ValueError, match="per-component bounds.*only when every bound is finite"):
        envs.from_gymnax(_Unbounded(), WalkParams(), feature=lambda s: s.pos, region=regions.ball([0.0, 2.0], 0.8),
                         classes=regions.SideAtCrossing(along=1, at=2.0))
