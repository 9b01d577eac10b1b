"""Small helpers shared by the benchmark scripts: a watchdog, timing, a table and a JSON file."""

from __future__ import annotations

import faulthandler
import json
import os
import platform
import sys
import time
from contextlib import contextmanager
from pathlib import Path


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


class Timer:
    def __enter__(self):
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.start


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
    """Measured dense f32 ``n × n`` matmul throughput of one device (GFLOP/s, best of ``repeats``)."""
    import jax
    import jax.numpy as jnp

    a = jax.device_put(jnp.ones((n, n), jnp.float32), jax.devices()[0])
    _, best = compile_and_time(jax.jit(lambda x: x @ x), a, repeats=repeats)
    return 2 * n**3 / best / 1e9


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
