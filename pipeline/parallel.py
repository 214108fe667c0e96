"""One executor interface for the evaluation grid: a local process pool, or a Dask cluster.

`executor.map(fn, items, progress=...)` returns `[fn(x) for x in items]` in the order of `items`,
whatever order the work finished in, so results never depend on the executor or worker count.

Local workers never outlive the run: an interrupt (SIGINT, SIGTERM, any exception) cancels what is
queued and terminates the workers before it propagates, and each worker asks the kernel to end it
when its parent dies (Linux `PR_SET_PDEATHSIG`), so even a SIGKILL of the parent leaves no
orphan. A worker also checks, between tasks, that its parent is still alive.
"""

import ctypes
import multiprocessing as mp
import os
import signal
from concurrent.futures import ProcessPoolExecutor, as_completed

from tqdm import tqdm


class LocalExecutor:
    """`workers` processes (spawned: no state leaks in from the parent); 1 runs inline."""

    def __init__(self, workers: int = 0):
        self.workers = workers or os.cpu_count() or 1

    def map(self, fn, items, progress: str | None = None) -> list:
        items = list(items)
        bar = tqdm(total=len(items), desc=progress, unit="ep", disable=progress is None)
        if self.workers == 1:
            out = []
            for x in items:
                out.append(fn(x))
                bar.update()
            bar.close()
            return out
        out = [None] * len(items)
        pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                   initializer=_die_with_parent, initargs=(os.getpid(),))
        try:
            futures = {pool.submit(_guarded, fn, x): i for i, x in enumerate(items)}
            for f in as_completed(futures):
                out[futures[f]] = f.result()
                bar.update()
        except BaseException:
            _terminate(pool)
            raise
        finally:
            bar.close()
        pool.shutdown(wait=True)
        return out


_PARENT = None


def _die_with_parent(parent: int) -> None:
    """Worker initializer: the kernel sends SIGTERM when the parent dies; Ctrl-C in the
    terminal is the parent's to handle."""
    global _PARENT
    _PARENT = parent
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the check in _guarded still ends an orphan between tasks
    if os.getppid() != parent:
        os._exit(1)


def _guarded(fn, x):
    if _PARENT is not None and os.getppid() != _PARENT:
        os._exit(1)
    return fn(x)


def _terminate(pool: ProcessPoolExecutor) -> None:
    for p in list(getattr(pool, "_processes", {}).values()):
        if p.is_alive():
            p.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


class DaskExecutor:
    """The same grid on an existing Dask distributed cluster (the optional `dask` extra)."""

    def __init__(self, address: str | object):
        try:
            from distributed import Client
        except ImportError as err:  # pragma: no cover - the locked environment has it
            raise RuntimeError("evaluate.executor=dask needs the 'distributed' package "
                               "(pip install '.[dask]')") from err
        self.client = address if hasattr(address, "submit") else Client(address)

    def map(self, fn, items, progress: str | None = None) -> list:
        from distributed import as_completed as dask_completed
        items = list(items)
        futures = self.client.map(fn, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out = [None] * len(items)
        bar = tqdm(total=len(items), desc=progress, unit="ep", disable=progress is None)
        for f in dask_completed(futures):
            out[index[f.key]] = f.result()
            bar.update()
        bar.close()
        return out


def make_executor(kind: str, workers: int = 0, scheduler: str = ""):
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "dask":
        if not scheduler:
            raise ValueError("evaluate.executor=dask needs evaluate.scheduler (a scheduler "
                             "address such as tcp://host:8786)")
        return DaskExecutor(scheduler)
    raise ValueError(f"unknown executor {kind!r}; allowed: local, dask")
