"""Base class of the MJX environments: a static ``mjx.Model`` on the env object, ``n_substeps`` physics steps
by ``lax.scan``, and a tiny traced physics state.

Design rules (``docs/physics.md``, measured on a 2-core CPU):

* **The barrier is never in the model.** Barriers are reward/oracle functions of the state, so every α, mask and
  scale shares one compiled program (a colliding barrier also halves MJX throughput).
* **Solver settings are explicit** (iterations, line-search iterations): MJCF's defaults (100 / 50) cost a lot
  under ``vmap``.
* **The traced state is ``qpos``/``qvel`` only** (:class:`PhysicsState`); every env step rebuilds ``mjx.Data``
  from a template and runs the full pipeline, so ``reset`` needs no physics call and stays cheap under the
  :class:`~envs.core.AutoReset` select. (The solver's warm start across env steps is lost; with a few iterations
  per substep it does not matter.)
* MuJoCo is imported only by the modules of MJX envs (``import envs`` does not load it).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from flax import struct
from jax.extend.core import jaxpr_as_fun
from mujoco import mjx

from envs.core import NamedTargetEnv, batched_like


@struct.dataclass
class PhysicsState:
    """qpos: f[NQ]; qvel: f[NV]."""

    qpos: jax.Array
    qvel: jax.Array


class MJXEnv(NamedTargetEnv):
    """An env whose dynamics are an MJCF model stepped by MJX. Subclasses call :meth:`_load` with their XML."""

    #: physics substeps per env step
    n_substeps: int = 1
    def _load(self, xml: str, timestep: float, n_substeps: int, iterations: int = 1, ls_iterations: int = 4,
              integrator: int = mujoco.mjtIntegrator.mjINT_EULER) -> None:
        mj = mujoco.MjModel.from_xml_string(xml)
        mj.opt.timestep = float(timestep)
        mj.opt.iterations = int(iterations)
        mj.opt.ls_iterations = int(ls_iterations)
        mj.opt.integrator = integrator
        self.mj_model = mj
        self.n_substeps = int(n_substeps)
        self.model = mjx.put_model(mj)
        self._data0 = mjx.make_data(self.model)
        self._substep_programs: dict = {}  # (tree, shapes) -> (ClosedJaxpr, out shapes), see _substeps

    @property
    def control_dt(self) -> float:
        """Seconds per env step."""
        return float(self.mj_model.opt.timestep) * self.n_substeps

    def physics(self, ps: PhysicsState, xfrc_applied: jax.Array | None = None,
                ctrl: jax.Array | None = None) -> Any:
        """``n_substeps`` MJX steps from ``ps`` with the given body forces ``f[NBODY, 6]`` / controls held
        constant. Returns the final ``mjx.Data`` (positions, velocities, geometry poses)."""
        d = self._data0.replace(qpos=ps.qpos.astype(self._data0.qpos.dtype),
                                qvel=ps.qvel.astype(self._data0.qvel.dtype))
        if xfrc_applied is not None:
            d = d.replace(xfrc_applied=xfrc_applied.astype(d.xfrc_applied.dtype))
        if ctrl is not None:
            d = d.replace(ctrl=ctrl.astype(d.ctrl.dtype))
        return self._substeps(d)

    def _substeps(self, d: Any) -> Any:
        """``n_substeps`` MJX steps of ``mjx.Data``. MJX's Python is traced once per env and input shape and its
        program replayed at every call (``jaxpr_as_fun``: the same operations and constants, so the same compiled
        code): a program that steps the env in two places (the rollout, the evaluation episode) pays the trace
        once (4–5 s for the lander on this CPU).

        The key names the abstract mesh in scope: a program traced inside ``shard_map`` (manual axes) carries that
        mesh in its avals and cannot be replayed outside it (a trajectory recorded under plain ``jit``), and vice
        versa (``ValueError: Mesh for all inputs should be equal``)."""
        leaves, treedef = jax.tree.flatten(d)
        key = (treedef, tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves), jax.config.jax_enable_x64,
               jax.sharding.get_abstract_mesh())
        if key not in self._substep_programs:
            spec = jax.tree.unflatten(treedef, [jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)) for x in leaves])
            self._substep_programs[key] = jax.make_jaxpr(self._run_substeps, return_shape=True)(spec)
        program, out_shape = self._substep_programs[key]
        return jax.tree.unflatten(jax.tree.structure(out_shape), jaxpr_as_fun(program)(*leaves))

    def _run_substeps(self, d: Any) -> Any:
        d = batched_like(d, d.qpos)  # under vmap every field batched from the start: one batching pass of the scan
        return jax.lax.scan(lambda d, _: (mjx.step(self.model, d), None), d, None, length=self.n_substeps)[0]

    def body_id(self, name: str) -> int:
        return int(mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, name))

    def geom_id(self, name: str) -> int:
        return int(mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, name))


def zeros_xfrc(env: MJXEnv, dtype=jnp.float32) -> jax.Array:
    """``f[NBODY, 6]`` zeros."""
    return jnp.zeros((env.mj_model.nbody, 6), dtype)
