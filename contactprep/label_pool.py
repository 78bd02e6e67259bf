"""label's worker processes: ``task(match, settings)`` over the match records, in order.

``results_inline`` runs the task in this process (one worker), ``results_pool`` in a pool
of forked (or spawned, ``start_method``) processes that survives a worker's death. Both
yield ``(task, result)`` in task order, so the parent indexes the same shards whatever the
number of workers. ``label``'s tasks are whole shards (a worker writes the file) or, after a
worker died, single motions.
The settings travel once to each worker; a task is a module-level function (spawned workers
import it by name).
"""
from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

_SETTINGS = None  # this worker's settings, from _init_worker
_PARENT = None    # the pid of this worker's parent, from _init_worker


def _exit_with_parent(parent: int) -> None:
    # A SIGKILLed parent cannot stop its workers, and a spawned worker never sees EOF on its
    # task queue (it holds a copy of the writing end): leave as soon as the parent is gone.
    while True:
        time.sleep(0.1)
        if os.getppid() != parent:
            os._exit(1)


def _init_worker(settings, parent: int | None = None, threads: int = 1) -> None:
    global _SETTINGS, _PARENT
    _SETTINGS, _PARENT = settings, parent
    if parent is not None:  # the parent's pid, passed by it: it may be dead already
        if os.getppid() != parent:
            os._exit(1)
        import threading
        threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    if "torch" in sys.modules:  # thread pools of several workers would fight for the cores
        sys.modules["torch"].set_num_threads(threads)
    # The same for BLAS: the workers are the parallelism. A forked child's OpenBLAS starts
    # its threads again at the first matrix product (the FK's), and they spin between the
    # products, taking a share of the cores from the other workers (~7 % of a run's CPU).
    from threadpoolctl import threadpool_limits
    threadpool_limits(threads, user_api="blas")


def parent_alive() -> bool:
    """False in a worker whose parent is gone (True outside a pool)."""
    return _PARENT is None or os.getppid() == _PARENT


def _run(task, match: dict):
    return task(match, _SETTINGS)


def results_inline(tasks, settings, task):
    """Yield (match, task(match, settings)) in task order, in this process."""
    for m in tasks:
        yield m, task(m, settings)


# Tasks in flight per worker: enough that a worker never waits for the parent. A shard task's
# result is a few numbers; a single motion's (the retries after a crash: its checked record)
# ~270 kB per 1000 frames, so 8 per worker stays small either way.
WINDOW_PER_WORKER = 8


def _died(m) -> tuple:
    return "error", (f"{m.get('amass_path')}: the worker process died while labelling it "
                     f"(killed or out of memory)")


def _other_threads() -> list:
    """This process's other threads that could hold a lock at a fork: all but tqdm's
    monitor, which tqdm starts with any bar (a disabled one too, so ``match_all`` before
    ``label_all`` in one process started it) and which only sleeps and reads tqdm's own
    list of bars, never used by a worker."""
    import threading

    others = [t for t in threading.enumerate() if t is not threading.current_thread()]
    monitor = getattr(sys.modules.get("tqdm._monitor"), "TMonitor", None)
    return [t for t in others if monitor is None or not isinstance(t, monitor)]


def start_method() -> str:
    """How workers start: forked where the platform can (no interpreter start-up and imports:
    ~0.35 s of a worker's CPU at each pool start), spawned where it cannot, where this
    process has loaded torch (whose thread pools a forked child must not inherit) or runs
    other threads (a notebook's, an app's: one may hold a lock at the fork;
    ``_other_threads``)."""
    import multiprocessing as mp

    if "fork" in mp.get_all_start_methods() and "torch" not in sys.modules and not _other_threads():
        return "fork"
    return "spawn"


def results_pool(tasks, settings, workers: int, task, *, died=_died):
    """Yield (match, task(match, settings)) in task order from a pool of workers
    (``start_method``).

    At most ``WINDOW_PER_WORKER * workers`` tasks are in flight (bounded memory; enough that
    no worker waits for the parent to collect a result). If a worker dies (killed,
    out of memory) the pool is rebuilt and the tasks that were in flight are rerun one at a
    time, so only the one that kills a worker on its own is reported as an error, as
    ``died(task)``.
    """
    import multiprocessing as mp

    ctx = mp.get_context(start_method())
    pending = list(tasks)[::-1]   # stack: pop() gives the next task in order
    window = WINDOW_PER_WORKER * workers
    suspects: list = []           # tasks to rerun alone after a crash

    def new_pool():
        return ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                   initializer=_init_worker, initargs=(settings, os.getpid()))

    pool = new_pool()
    try:
        while pending or suspects:
            if suspects:
                m = suspects.pop(0)
                try:
                    yield m, pool.submit(_run, task, m).result()
                except BrokenProcessPool:
                    pool.shutdown(cancel_futures=True)
                    pool = new_pool()
                    yield m, died(m)
                continue
            inflight = []
            try:
                while pending or inflight:
                    while pending and len(inflight) < window:
                        m = pending.pop()
                        inflight.append((m, pool.submit(_run, task, m)))
                    m, fut = inflight[0]
                    res = fut.result()
                    inflight.pop(0)
                    yield m, res
            except BrokenProcessPool:
                pool.shutdown(cancel_futures=True)
                pool = new_pool()
                suspects = [m for m, _ in inflight]
    finally:
        pool.shutdown(cancel_futures=True)


__all__ = ["results_inline", "results_pool", "parent_alive", "start_method", "WINDOW_PER_WORKER"]
