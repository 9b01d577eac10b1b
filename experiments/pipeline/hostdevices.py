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


def init_distributed(spec: str | None) -> tuple[int, int]:
    """Join a multi-process run (``jax.distributed``) before any JAX computation. ``spec``:
    ``"HOST:PORT,N,I"`` (coordinator address, number of processes, this process's index; process 0 listens on
    PORT) or ``"auto"`` (SLURM / Open MPI: JAX reads the cluster from the environment); None: one process.
    Returns ``(process index, process count)``."""
    if not spec:
        return 0, 1
    import jax

    if spec == "auto":
        jax.distributed.initialize()
    else:
        try:
            address, n, i = spec.split(",")
            n, i = int(n), int(i)
        except ValueError:
            raise ValueError(f"--distributed takes HOST:PORT,N,I (e.g. localhost:12355,2,0) or auto; got {spec!r}")
        if not 0 <= i < n:
            raise ValueError(f"--distributed: process index {i} must be in [0, {n})")
        jax.distributed.initialize(coordinator_address=address, num_processes=n, process_id=i)
    return jax.process_index(), jax.process_count()
