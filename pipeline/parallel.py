"""One executor interface for the evaluation grid: a local process pool, or a Dask cluster.

`executor.map(fn, items, progress=...)` returns `[fn(x) for x in items]` in the order of `items`,
whatever order the work finished in, so results never depend on the executor or worker count.
"""

import multiprocessing as mp
import os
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
        with ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(fn, x): i for i, x in enumerate(items)}
            for f in as_completed(futures):
                out[futures[f]] = f.result()
                bar.update()
        bar.close()
        return out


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
