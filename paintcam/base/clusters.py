"""A Dask cluster to run work on (``dask.distributed``): the user's, or a local one on this machine.

:func:`open_cluster` gives a connected ``Client``:

- ``scheduler`` given (``tcp://host:8786``, ``--scheduler``): the user's running cluster. An address that
  does not answer within ``timeout_s`` is one :class:`InputError` line naming it.
- otherwise a ``LocalCluster`` of process workers, one per core (``workers`` to choose), one thread each
  (paintcam's solvers are memory-bound: two plans at once on the 2-core development machine each ran 2.5 x
  slower than alone, so more threads per process buy nothing), each with a memory limit: its share of
  ``memory_fraction`` of the memory available now. Its dashboard is off and its logs are quiet.
- The local workers' threads (:func:`worker_environ`): each worker's OpenMP, BLAS and OpenCV run on its
  share of the cores. Left at OpenCV's default (every core in every worker), two workers on this 2-core
  machine planned a 1600 px picture in 16 tiles in 259 s, one worker in 170 s; with one thread a worker,
  99 s.
- The local workers' allocator (:data:`WORKER_ENVIRON`): Dask's nanny sets ``MALLOC_TRIM_THRESHOLD_`` in its
  workers, and glibc then stops raising its mmap threshold, so every temporary array over 128 KiB is mapped
  and unmapped afresh. The solvers make thousands of them: one 458 x 458 px tile of the paper case solved in
  9.7 s in such a worker, 3.7 s in the main process, and 2.9 s with the thresholds below. A cluster of your
  own (``--scheduler``) wants the same in its workers' environment.

Whoever runs tasks on it sets their retries: a worker that dies (killed, out of memory) has its tasks
rescheduled on the others by Dask itself, and the nanny starts a new worker in its place.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from typing import Any

from .errors import InputError, ResourceError
from .files import die_with_parent
from .images import available_memory_bytes

__all__ = ["WORKER_ENVIRON", "cluster_figures", "core_share", "open_cluster", "pool_worker", "submit", "worker_environ"]

# glibc's allocator in a local worker: keep freed memory (trim above 2 GiB) and map only arrays over 32 MiB
WORKER_ENVIRON = {"MALLOC_TRIM_THRESHOLD_": str(2 ** 31), "MALLOC_MMAP_THRESHOLD_": str(2 ** 25),
                  "MALLOC_TOP_PAD_": str(2 ** 26)}


THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")


def core_share(workers: int) -> int:
    """Each of ``workers`` processes' share of this machine's cores (at least one)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def worker_environ(workers: int) -> dict[str, str]:
    """The environment of ``workers`` local workers: :data:`WORKER_ENVIRON`, and each worker's share of this
    machine's cores for OpenMP, BLAS and OpenCV's own threads (Dask's default environment sets 1 for the
    first three; it is replaced here, so they are set again, with OpenCV's, which Dask leaves alone)."""
    share = str(core_share(workers))
    return {**WORKER_ENVIRON, **{k: share for k in THREAD_VARIABLES}}


def pool_worker(parent_pid: int, workers: int) -> None:
    """The initializer of one of ``workers`` pool processes (``ProcessPoolExecutor`` with the ``spawn``
    context): it dies with ``parent_pid`` (:func:`~paintcam.base.files.die_with_parent`) and runs OpenCV on its
    share of the cores. Left alone, each worker runs OpenCV on every core: two workers on 2 cores ran four
    threads, and each plan took 2.5 x its time alone.

    Not for forked workers: a forked child inherits its parent's OpenCV pool without its threads, and
    ``cv2.setNumThreads`` then waits for them for ever (seen here once the parent had run any parallel OpenCV
    call). A spawned child starts with no pool.
    """
    import cv2

    die_with_parent(parent_pid)
    cv2.setNumThreads(core_share(workers))


def _local_workers(workers: int | None) -> int:
    n = os.cpu_count() or 1
    if workers is None:
        return n
    if not (isinstance(workers, int) and workers >= 1):
        raise InputError(f"--workers must be a whole number >= 1, not {workers!r}")
    return workers


@contextlib.contextmanager
def open_cluster(scheduler: str | None = None, workers: int | None = None, memory_fraction: float = 0.8,
            timeout_s: float = 10.0) -> Iterator[Any]:
    """A ``dask.distributed.Client`` on ``scheduler``, or on a local cluster of ``workers`` processes (one
    per core by default), closed on exit."""
    try:
        import dask
        from dask.distributed import Client, LocalCluster
    except ImportError as e:  # pragma: no cover - a dependency of paintcam
        raise ResourceError(f"tiled planning needs dask.distributed ({e}); pip install 'dask[distributed]'") from e
    if scheduler is not None:
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise InputError(f"--scheduler must be a Dask scheduler's address such as tcp://host:8786, "
                             f"not {scheduler!r}")
        try:
            client = Client(scheduler, timeout=f"{timeout_s}s")
        except (OSError, TimeoutError, ValueError, TypeError) as e:
            reason = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered there within {timeout_s:g} s "
                             f"({reason}); start one (dask scheduler) or leave --scheduler out to use this "
                             f"machine") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = _local_workers(workers)
    limit = int(memory_fraction * available_memory_bytes() / n)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": worker_environ(n)}):
        local = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, memory_limit=limit,
                             dashboard_address=":0", silence_logs=logging.ERROR)
    client = Client(local)
    try:
        yield client
    finally:
        client.close()
        local.close()


def submit(client: Any, fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``client.submit(fn, *args, **kwargs)`` without Dask's note on large graphs: paintcam sends a task's data
    with it (a tile's points, a station's plan), so that a retry on another worker still has it (scattered
    data dies with its worker)."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sending large graph", category=UserWarning)
        return client.submit(fn, *args, **kwargs)


def cluster_figures(client: Any) -> dict[str, Any]:
    """What the client runs on: the scheduler's address, the workers, their threads and memory limits."""
    info = client.scheduler_info()
    ws = info.get("workers", {})
    return {"scheduler": info.get("address", ""), "workers": len(ws),
            "threads": int(sum(w.get("nthreads", 0) for w in ws.values())),
            "memory_limit_bytes": [int(w.get("memory_limit", 0) or 0) for w in ws.values()]}
