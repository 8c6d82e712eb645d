"""The XLA:CPU runtime for long sequential runs: a CPU client whose thread pool has one thread.

Why (measured 2026-12-12 on the 2-core development Xeon, 20-minute mean-value drive cycle,
``simulate_mean_value``, best of 3 after compilation, side by side in one session):

| process | drive cycle | 40-point batch, 1 thread | 40-point batch, 2 threads |
|---|---|---|---|
| default (XLA sees 2 cores) | 1.65–2.0 s | 0.26–0.51 s | 0.18 s |
| under ``taskset -c 0`` | 1.30–1.35 s | | |
| :func:`serial_cpu_runtime` (2 cores free) | 1.25–1.30 s | 0.27 s | 0.29 s |

XLA:CPU sizes its thread pool from the cores the process may use **when the CPU client is
created** (the first JAX computation). A sequential program made of many small kernels — a
diffrax ``while`` loop over a ~20-state right-hand side, the mean-value model's long runs — runs
~1.4× slower with a 2-thread pool than with a 1-thread one, whatever core it runs on: pinning
every thread to one core *after* the client exists does not help (2.7–3.0 s), restricting the
process *before* it does (``taskset``, or this function) does. No XLA flag changes the pool
(``xla_cpu_multi_thread_eigen``, ``jax_cpu_enable_async_dispatch`` and the scheduler flags were
measured: no effect). The price: XLA runs one program at a time, so the thread-per-core batches
(:class:`cyclerail.simulation._Threaded`) no longer overlap (0.29 s instead of 0.18 s above), and
:func:`cyclerail.simulation.default_workers` returns 1 in such a process. The cycle model is not
affected either way (2 revolutions: 1.20–1.27 s in both).

So ``cyclerail simulate --model mean-value`` without ``--points`` (one sequential run) calls
:func:`serial_cpu_runtime` before its first computation; a Python user with long mean-value runs
calls it first thing (``import cyclerail`` itself runs no JAX computation, so the client does not
exist yet). Batches keep the default runtime.
"""

from __future__ import annotations

import os

__all__ = ["serial_cpu_runtime", "is_serial"]

_state = {"serial": False}  # mirrors a process-wide fact: the XLA CPU client was made with one thread


def _client_exists() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - another jax layout: assume the worst
        return True
    check = getattr(xla_bridge, "backends_are_initialized", None)
    if check is not None:
        return bool(check())
    return bool(getattr(xla_bridge, "_backends", True))


def serial_cpu_runtime() -> bool:
    """Create JAX's CPU client with a one-thread XLA pool (module docstring); True if done.

    The calling thread is restricted to one of its cores while the client is created (its
    threads inherit the mask and XLA counts one core), then every thread of the process gets the
    original mask back, so the process still uses all its cores for everything else. Returns
    False, changing nothing, when the client already exists (a JAX computation has run: call it
    first), when the platform has no ``sched_setaffinity`` (not Linux), or when the process may
    use one core anyway (nothing to gain).
    """
    if _state["serial"]:
        return True
    if not hasattr(os, "sched_setaffinity") or _client_exists():
        return False
    full = os.sched_getaffinity(0)
    if len(full) <= 1:
        return False
    import jax

    os.sched_setaffinity(0, {min(full)})
    try:
        jax.devices("cpu")  # creates the CPU client now, with XLA counting one core
    finally:
        os.sched_setaffinity(0, full)
        for tid in os.listdir("/proc/self/task"):  # the threads XLA just made: free them again
            try:
                os.sched_setaffinity(int(tid), full)
            except OSError:  # pragma: no cover - a thread that ended meanwhile
                pass
    _state["serial"] = True
    return True


def is_serial() -> bool:
    """Whether this process's CPU client was made by :func:`serial_cpu_runtime`."""
    return _state["serial"]
