"""One executor interface for the evaluation grid and training's data collection: a local process
pool, or a Dask cluster.

`executor.map(fn, items, progress=...)` returns `[fn(x) for x in items]` in the order of `items`,
whatever order the work finished in, so results never depend on the executor or worker count.
`executor.submit(fn, items)` starts the same work and returns at once; its `.result()` is that
list (the learner updates while actors collect). Used as a context manager (`with executor:`),
a local pool stays up across calls and is shut down at the end; otherwise each `map` starts and
stops its own.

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


class Pending:
    """Work started by `submit`; `result()` gives the results in the order of the items."""

    def __init__(self, collect, bar=None):
        self._collect, self._bar = collect, bar

    def result(self) -> list:
        try:
            return self._collect(self._bar)
        finally:
            if self._bar is not None:
                self._bar.close()


class LocalExecutor:
    """`workers` processes (spawned: no state leaks in from the parent); 1 runs inline (when the
    result is asked for)."""

    def __init__(self, workers: int = 0):
        self.workers = workers or os.cpu_count() or 1
        self._pool: ProcessPoolExecutor | None = None
        self._depth = 0          # nested `with` blocks: the pool lives until the outermost ends

    def __enter__(self):
        self._depth += 1
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self._depth -= 1
        if exc_type is not None:
            self._abort()        # an interrupt or error: end the workers, do not wait for them
        elif self._depth == 0:
            self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _the_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                             initializer=_die_with_parent,
                                             initargs=(os.getpid(),))
        return self._pool

    def submit(self, fn, items, progress: str | None = None) -> Pending:
        items = list(items)
        bar = tqdm(total=len(items), desc=progress, unit="ep", disable=progress is None)
        if self.workers == 1:
            def inline(bar):
                out = []
                for x in items:
                    out.append(fn(x))
                    bar.update()
                return out
            return Pending(inline, bar)
        pool = self._the_pool()
        try:
            futures = {pool.submit(_guarded, fn, x): i for i, x in enumerate(items)}
        except BaseException:
            self._abort()
            raise

        def gather(bar):
            out = [None] * len(items)
            try:
                for f in as_completed(futures):
                    out[futures[f]] = f.result()
                    bar.update()
            except BaseException:
                self._abort()
                raise
            return out
        return Pending(gather, bar)

    def map(self, fn, items, progress: str | None = None) -> list:
        out = self.submit(fn, items, progress).result()
        if self._depth == 0:
            self.close()
        return out

    def _abort(self) -> None:
        if self._pool is not None:
            _terminate(self._pool)
            self._pool = None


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

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass   # the cluster is the caller's

    def submit(self, fn, items, progress: str | None = None) -> Pending:
        from distributed import as_completed as dask_completed
        items = list(items)
        futures = self.client.map(fn, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        bar = tqdm(total=len(items), desc=progress, unit="ep", disable=progress is None)

        def gather(bar):
            out = [None] * len(items)
            for f in dask_completed(futures):
                out[index[f.key]] = f.result()
                bar.update()
            return out
        return Pending(gather, bar)

    def map(self, fn, items, progress: str | None = None) -> list:
        return self.submit(fn, items, progress).result()


def make_executor(kind: str, workers: int = 0, scheduler: str = "", section: str = "evaluate"):
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "dask":
        if not scheduler:
            raise ValueError(f"{section}.executor=dask needs {section}.scheduler (a scheduler "
                             "address such as tcp://host:8786)")
        return DaskExecutor(scheduler)
    raise ValueError(f"unknown executor {kind!r}; allowed: local, dask")
