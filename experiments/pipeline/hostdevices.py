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


#: hosts that mean every interface: the coordinator is left to bind them (JAX's default) when given one
WILDCARD_HOSTS = ("0.0.0.0", "::", "[::]", "*", "")


def init_distributed(spec: str | None, timeout_s: float = 60.0) -> tuple[int, int]:
    """Join a multi-process run (``jax.distributed``) before any JAX computation. ``spec``:
    ``"HOST:PORT,N,I"`` (coordinator address, number of processes, this process's index; process 0 listens on
    PORT) or ``"auto"`` (SLURM / Open MPI: JAX reads the cluster from the environment); None: one process.
    Returns ``(process index, process count)``.

    Process 0's coordinator binds to HOST:PORT itself (``coordinator_bind_address``) unless HOST is a wildcard
    (:data:`WILDCARD_HOSTS`): JAX's default binds every interface, and the coordinator has no authentication.
    Every process that has not joined within ``timeout_s`` seconds ends with one line naming HOST:PORT and exit
    status 2 (JAX's own timeout aborts the process with a C++ stack trace, so a watchdog ends it first)."""
    if not spec:
        return 0, 1
    import jax

    if spec == "auto":
        with _watchdog(timeout_s, "the coordinator of the cluster (--distributed auto)", None, None):
            jax.distributed.initialize(initialization_timeout=int(timeout_s) + JAX_GRACE_S)
    else:
        try:
            address, n, i = spec.split(",")
            n, i = int(n), int(i)
        except ValueError:
            raise ValueError(f"--distributed takes HOST:PORT,N,I (e.g. localhost:12355,2,0) or auto; got {spec!r}")
        if not 0 <= i < n:
            raise ValueError(f"--distributed: process index {i} must be in [0, {n})")
        host, _, port = address.rpartition(":")
        bind = address if host not in WILDCARD_HOSTS else None
        with _watchdog(timeout_s, address, i, n):
            jax.distributed.initialize(coordinator_address=address, num_processes=n, process_id=i,
                                       coordinator_bind_address=bind,
                                       initialization_timeout=int(timeout_s) + JAX_GRACE_S)
    return jax.process_index(), jax.process_count()


#: JAX's own initialisation timeout is the watchdog's plus this, so the watchdog's one line comes first
JAX_GRACE_S = 30


class _watchdog:
    """End the process with one line and exit status 2 if the block has not finished within ``timeout_s``."""

    def __init__(self, timeout_s: float, address: str, index: int | None, n: int | None):
        import threading

        self.timer = threading.Timer(timeout_s, self._fire)
        self.timer.daemon = True
        self.timeout_s, self.address, self.index, self.n = timeout_s, address, index, n

    def __enter__(self):
        self.timer.start()

    def __exit__(self, *exc):
        self.timer.cancel()

    def _fire(self) -> None:
        print(f"error: {distributed_timeout_message(self.address, self.index, self.n, self.timeout_s)}",
              file=sys.stderr, flush=True)
        os._exit(2)  # the main thread is inside JAX's C++ connect: nothing else can end it cleanly


def distributed_timeout_message(address: str, index: int | None, n: int | None, timeout_s: float) -> str:
    """The one line of a join that timed out: who waited, for what, at which HOST:PORT, and what to do."""
    who = f"process {index} of {n}" if index is not None else "this process"
    if index == 0:
        what = f"the other {n - 1} process(es) did not all join the coordinator at {address}"
    elif index is None:
        what = f"{address} did not bring every process together"
    else:
        what = (f"the coordinator at {address} is up but not every process joined"
                if _listens(address) else f"no coordinator answers at {address}")
    return (f"--distributed: {what} within {timeout_s:g} s ({who}); start every process with the same HOST:PORT "
            f"and N (process 0 first), check that the port is reachable, or raise --distributed-timeout")


def _listens(address: str) -> bool:
    import socket

    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=2):
            return True
    except (OSError, ValueError):
        return False
