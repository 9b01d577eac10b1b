"""Split the CPU into one XLA host device per core, before JAX initialises (DESIGN §6).

One XLA CPU device does not keep both cores of a 2-core machine busy; with ``n`` forced host devices a
run axis sharded over them does. Import and call :func:`use_host_devices` before the first ``import jax``
in a process (entry points only; libraries never touch XLA flags)."""

from __future__ import annotations

import os
import sys

FLAG = "--xla_force_host_platform_device_count"


def use_host_devices(n: int | None = None) -> int:
    """Ask XLA for ``n`` CPU devices (default: the number of cores). Returns the number requested.

    Raises ``RuntimeError`` if JAX's backend is already initialised, since the flag would be ignored."""
    n = n or os.cpu_count() or 1
    if "jax" in sys.modules:
        import jax

        if jax._src.xla_bridge.backends_are_initialized():  # noqa: SLF001 - no public predicate exists
            if jax.device_count() != n:
                raise RuntimeError(f"JAX already initialised with {jax.device_count()} devices; cannot set {n}")
            return n
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(FLAG)]
    os.environ["XLA_FLAGS"] = " ".join(flags + [f"{FLAG}={n}"])
    return n
