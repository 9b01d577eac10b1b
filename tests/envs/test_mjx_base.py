"""The MJX base (``envs.mjx_base``): its substep program, traced once per input shape and replayed, on a tiny
pendulum model (one hinge) so that the test compiles in a few seconds."""

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from envs.mjx_base import MJXEnv, PhysicsState
from experiments.pipeline.runner import per_device, put, run_mesh

PENDULUM = """<mujoco><worldbody><body name="pole"><joint name="hinge" type="hinge" axis="0 1 0"/>
<geom type="capsule" fromto="0 0 0 0 0 -1" size="0.05" mass="1"/></body></worldbody>
<actuator><motor joint="hinge"/></actuator></mujoco>"""


class Pendulum:
    """Only the physics half of an :class:`~envs.mjx_base.MJXEnv` (its methods, none of an env's contract)."""

    _load, physics, _substeps, _run_substeps = MJXEnv._load, MJXEnv.physics, MJXEnv._substeps, MJXEnv._run_substeps

    def __init__(self):
        self._load(PENDULUM, timestep=0.01, n_substeps=2)


def test_the_substep_replay_serves_shard_map_and_plain_jit_alike():
    """A substep program traced inside the runner's ``jit(shard_map(vmap))`` carries its manual mesh, so replaying
    it under a plain ``jit(vmap)`` of the same shapes (the sweep's trajectory recording after training) raised
    "Mesh for all inputs should be equal" from d26a74a to 22b7fd6 (``sweep lunar --quick``, ``sweep ant --quick``).
    The cache is keyed by the abstract mesh; both orders give the same physics."""
    env = Pendulum()
    n = jax.device_count()
    qpos = put(jnp.linspace(0.1, 0.5, n)[:, None], NamedSharding(run_mesh(), PartitionSpec("runs")))
    # the step mixes the replayed physics with its input (as an env step does: reward shaping, observations)
    swing = lambda q: env.physics(PhysicsState(qpos=q, qvel=jnp.zeros_like(q))).qpos - q  # noqa: E731
    sharded = per_device(swing)(qpos)
    plain = jax.jit(jax.vmap(swing))(qpos)
    np.testing.assert_array_equal(np.asarray(sharded), np.asarray(plain))
    assert np.all(np.abs(np.asarray(plain)) > 0)  # it swung
