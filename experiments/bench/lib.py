"""Small helpers shared by the benchmark scripts: a watchdog, timing, a table and a JSON file."""

from __future__ import annotations

import faulthandler
import json
import os
import platform
import sys
from contextlib import contextmanager
from pathlib import Path

from experiments.pipeline.timing import Timer  # noqa: F401  (the benchmarks' import of it)


@contextmanager
def watchdog(seconds: float, what: str):
    """Kill the process (with every thread's traceback on stderr) if the block runs past ``seconds``.

    A benchmark must time out rather than hang (a jitted vmapped PPO was seen to hang on jax 0.10.2)."""
    print(f"[watchdog] {what}: limit {seconds:.0f}s", file=sys.stderr, flush=True)
    faulthandler.dump_traceback_later(seconds, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def compile_and_time(fn, *args, repeats: int = 3) -> tuple[float, float]:
    """``(compile seconds, best run seconds)`` of the jitted ``fn`` on ``args``: compiled ahead of time, one
    warm-up call, then the best of ``repeats`` timed calls (each waits for the result)."""
    import jax

    with Timer() as tc:
        compiled = fn.lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    best = float("inf")
    for _ in range(repeats):
        with Timer() as t:
            jax.block_until_ready(compiled(*args))
        best = min(best, t.seconds)
    return tc.seconds, best


def matmul_gflops(n: int = 1024, repeats: int = 5) -> float:
    """Measured dense f32 ``n × n`` matmul throughput (GFLOP/s, best of ``repeats``) on the first device: XLA
    spreads one such product over every core (1.95 cores busy on the 2-core machine), so this is the machine's
    throughput, not one core's."""
    import jax
    import jax.numpy as jnp

    a = jax.device_put(jnp.ones((n, n), jnp.float32), jax.devices()[0])
    _, best = compile_and_time(jax.jit(lambda x: x @ x), a, repeats=repeats)
    return 2 * n**3 / best / 1e9


def mlp_matmul_gflops(towers: list[tuple[int, ...]], batch: int, runs: int, steps: int = 160, repeats: int = 3,
                      batched=None, place=None) -> float:
    """Dense f32 matmul throughput at a PPO minibatch step's own shapes (GFLOP/s of the whole program, best of
    ``repeats``): the ceiling for dense-layer FLOPs that small matmuls in a sequential loop allow here.
    ``batched(fn)``: how the per-run program is batched and jitted (default ``jit(vmap(fn))`` on one device;
    the benchmarks pass :func:`experiments.pipeline.runner.per_device` to spread the runs over the host devices as the
    trainer does) and ``place(tree)``: where its inputs go (default: the first device).

    ``towers``: the layer widths of each tower, e.g. ``[(7, 64, 64, 1), (7, 64, 64, 1)]``. The program is a
    ``scan`` of ``steps`` SGD steps on ``runs`` vmapped **linear** towers (no activation, loss = the sum of the
    outputs) over a ``[batch, in]`` input, each step the forward pass and the gradients with respect to the
    weights and the input: 3 × the forward pass's ``2·batch·Σ a·b`` FLOPs, as
    ``experiments.bench.ppo.ppo_flops_per_env_step`` counts a minibatch step, and nothing else but the
    ``w − 1e-6·g`` updates that chain the steps."""
    import jax
    import jax.numpy as jnp

    def weights(key):
        keys = jax.random.split(key, len(towers))
        return [[0.1 * jax.random.normal(k, (a, b)) for k, a, b in zip(jax.random.split(kt, len(w) - 1), w[:-1], w[1:])]
                for kt, w in zip(keys, towers)]

    def loss(params, x):
        out = 0.0
        for tower in params:
            h = x
            for w in tower:
                h = h @ w
            out = out + jnp.sum(h)
        return out

    def step(carry, _):
        params, x = carry
        gp, gx = jax.grad(loss, argnums=(0, 1))(params, x)
        return (jax.tree.map(lambda p, g: p - 1e-6 * g, params, gp), x - 1e-6 * gx), None

    batched = batched or (lambda fn: jax.jit(jax.vmap(fn)))
    place = place or (lambda tree: jax.device_put(tree, jax.devices()[0]))
    prog = batched(lambda p, x: jax.lax.scan(step, (p, x), None, length=steps)[0])
    params = jax.vmap(weights)(jax.random.split(jax.random.key(0), runs))
    params, x = place((params, jnp.ones((runs, batch, towers[0][0]), jnp.float32)))
    _, best = compile_and_time(prog, params, x, repeats=repeats)
    forward = 2 * batch * sum(a * b for w in towers for a, b in zip(w[:-1], w[1:]))
    return 3 * forward * steps * runs / best / 1e9


def machine_info() -> dict:
    import jax

    return {
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }


def print_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """``columns``: (key, header, format). Prints and returns a Markdown table."""
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    sep = "|" + "|".join("---:" for _ in columns) + "|"
    body = ["| " + " | ".join(format(r[k], f) if r.get(k) is not None else "-" for k, _, f in columns) + " |"
            for r in rows]
    text = "\n".join([head, sep, *body])
    print(text, flush=True)
    return text


def write_json(path: str | Path, payload: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2))
    print(f"wrote {path}", flush=True)
    return path
