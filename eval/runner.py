"""Running many tasks on a process pool or a Dask cluster, and studies into a resumable results store.

:func:`execute` is the one executor: it yields each task's outcome as soon as the
task finishes, on this process (``workers=1``), a local process pool, or a Dask
``Client``. :func:`run_stored` runs a study through it and writes each finished
run to its :class:`~eval.store.ResultStore` part at once, skipping runs whose key
is already stored.
"""

from __future__ import annotations

import functools
import json
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from imujoint import InputError
from imujoint.checks import is_integer

from .store import ResultStore, code_identity, run_key
from .study import RunSpec, _init_worker, run_one

__all__ = ["execute", "run_stored", "StudyRun", "connect_dask", "check_workers"]


def check_workers(workers: Any) -> int:
    """``workers`` as an int >= 1 (None: one per CPU); ValueError naming the valid values otherwise."""
    if workers is not None and not is_integer(workers):
        raise InputError(f"invalid workers={workers!r} (valid: an integer >= 1, or None for one per CPU)")
    n = (os.cpu_count() or 1) if workers is None else int(workers)
    if n < 1:
        raise InputError(f"invalid workers={workers!r} (valid: an integer >= 1, or None for one per CPU)")
    return n


def _guarded(fn: Callable[[Any], Any], item: Any) -> tuple[bool, Any]:
    """``(True, fn(item))``, or ``(False, "Type: message")`` if it raised (the rest of the tasks go on)."""
    try:
        return True, fn(item)
    except Exception as e:  # a failing task is reported by the caller, never fatal to the others
        last = traceback.extract_tb(e.__traceback__)[-1:]
        where = f" ({os.path.basename(last[0].filename)}:{last[0].lineno})" if last else ""
        return False, f"{type(e).__name__}: {e}{where}"


def execute(fn: Callable[[Any], Any], items: Sequence[Any], *, workers: int | None = 1, client: Any = None,
            progress: bool = True, desc: str = "tasks", unit: str = "task", initial: int = 0,
            total: int | None = None) -> Iterator[tuple[int, bool, Any]]:
    """Run ``fn`` on every item; yield ``(index, ok, result or error message)`` as each finishes.

    Parameters
    ----------
    fn : callable
        A picklable module-level function of one item.
    items : sequence
    workers : int or None
        Processes of the local pool (None: one per CPU; 1: in this process). Ignored with ``client``.
    client : dask.distributed.Client, optional
        Run on its cluster instead.
    progress, desc, unit, initial, total
        The tqdm bar (counts and ETA): ``initial`` tasks already done out of ``total`` (default: ``len(items)``).
    """
    from tqdm import tqdm

    n_workers = check_workers(workers)
    task = functools.partial(_guarded, fn)
    bar = tqdm(total=len(items) + initial if total is None else total, initial=initial, desc=desc, unit=unit,
               disable=not progress, file=sys.stderr, dynamic_ncols=True)
    try:
        if client is not None:
            from dask.distributed import as_completed

            futures = [client.submit(task, it, pure=False) for it in items]
            index = {f.key: i for i, f in enumerate(futures)}
            for fut in as_completed(futures):
                ok, res = fut.result()
                bar.update()
                yield index[fut.key], ok, res
        elif n_workers == 1 or len(items) <= 1:
            for i, it in enumerate(items):
                ok, res = task(it)
                bar.update()
                yield i, ok, res
        else:
            from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

            with ProcessPoolExecutor(min(n_workers, len(items)), initializer=_init_worker) as ex:
                pending = {ex.submit(task, it): i for i, it in enumerate(items)}
                try:
                    while pending:
                        done, _ = wait(pending, return_when=FIRST_COMPLETED)
                        for f in done:
                            i = pending.pop(f)
                            ok, res = f.result()
                            bar.update()
                            yield i, ok, res
                finally:
                    for f in pending:
                        f.cancel()
    finally:
        bar.close()


@dataclass
class StudyRun:
    """What :func:`run_stored` did.

    Attributes
    ----------
    rows : list of dict
        Every row of the study (stored earlier or now), in study order.
    ran, skipped : int
        Runs computed now; runs found in the store.
    failed : list of (int, str)
        Run index and error message of each run that raised (not stored: done again on the next resume).
    problems : list of StoreProblem
        Parts that could not be used (renamed ``_corrupt-*``; their runs were done again).
    wall_s, work_s, store_s : float
        Wall time of the runs computed now; sum of their in-worker run times; time spent writing parts.
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    ran: int = 0
    skipped: int = 0
    failed: list[tuple[int, str]] = field(default_factory=list)
    problems: list[Any] = field(default_factory=list)
    wall_s: float = 0.0
    work_s: float = 0.0
    store_s: float = 0.0

    @property
    def overhead(self) -> float:
        """Runner overhead relative to the run time: ``(wall * workers - work) / work`` is left to the caller;
        here the single-process form ``(wall - work) / work`` (NaN if nothing ran)."""
        return (self.wall_s - self.work_s) / self.work_s if self.work_s > 0 else float("nan")


def _stored_rows(spec: RunSpec, rows: list[dict[str, Any]], *, key: str, code: str, study: str,
                 index: int) -> list[dict[str, Any]]:
    out = []
    for mi, r in enumerate(rows):
        out.append({"key": key, "code": code, "study": study, "run_index": index, "method_index": mi, **r,
                    "estimator": spec.variants.get(r["method"], r["method"]),
                    "params_json": json.dumps(spec.params.get(r["method"], {}), sort_keys=True)})
    return out


def run_stored(specs: Sequence[RunSpec], store: ResultStore, *, name: str, workers: int | None = None,
               client: Any = None, progress: bool = True, source: str = "", log: Callable[[str], None] | None = None,
               ) -> StudyRun:
    """Run the specs not yet in ``store``, writing each finished run as its part; all rows in study order.

    Parameters
    ----------
    specs : sequence of RunSpec
    store : ResultStore
    name : str
        Study name, stored in every row and in the manifest.
    workers, client, progress
        As :func:`execute`.
    source : str
        The study file's text, kept in the manifest (so a report can tell what was run).
    log : callable, optional
        Receives one line per problem part and per failed run (default: stderr, above the progress bar).
    """
    from tqdm import tqdm

    say = log or (lambda s: tqdm.write(s, file=sys.stderr))
    check_workers(workers)
    code = code_identity()
    keys = [run_key(s, code) for s in specs]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise InputError(f"study {name}: expected distinct runs, got run {keys.index(dup)} twice")
    store.write_manifest({"name": name, "code": code, "keys": keys, "source": source})
    parts, problems = store.scan(quarantine=True)
    for p in problems:
        say(f"imujoint: warning: {store.path / p.name}: {p.reason}; its run is done again")
    todo = [i for i, k in enumerate(keys) if k not in parts]
    result = StudyRun(skipped=len(keys) - len(todo), problems=problems)
    t0 = time.perf_counter()
    for j, ok, res in execute(run_one, [specs[i] for i in todo], workers=workers, client=client, progress=progress,
                              desc=name, unit="run", initial=len(keys) - len(todo), total=len(keys)):
        i = todo[j]
        if not ok:
            result.failed.append((i, res))
            say(f"imujoint: error: run {i} ({specs[i].sim}) failed: {res}")
            continue
        t1 = time.perf_counter()
        store.write(keys[i], _stored_rows(specs[i], res, key=keys[i], code=code, study=name, index=i))
        result.store_s += time.perf_counter() - t1
        result.work_s += float(res[0]["run_s"]) if res else 0.0
        result.ran += 1
    result.wall_s = time.perf_counter() - t0
    order = {k: i for i, k in enumerate(keys)}
    rows = store.rows(keys)
    for r in rows:
        r["run_index"] = order[r["key"]]
    rows.sort(key=lambda r: (r["run_index"], r["method_index"]))
    result.rows = rows
    return result


def connect_dask(address: str, workers: int | None = None) -> tuple[Any, Any]:
    """``(client, cluster)`` for ``address``: ``"local"`` starts a LocalCluster of ``workers`` processes (one
    thread each; default 2), ``tcp://HOST:PORT`` connects to a running scheduler (cluster None).

    The workers' BLAS pools are limited to one thread, as in the local pool.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as e:
        raise InputError("--dask: expected dask[distributed] installed (pip install 'imujoint[dask]')") from e
    cluster = None
    if address == "local":
        cluster = LocalCluster(n_workers=check_workers(workers or 2), threads_per_worker=1, processes=True,
                               dashboard_address=":0")
        client = Client(cluster)
    elif address.startswith("tcp://"):
        try:
            client = Client(address, timeout=10)
        except OSError as e:
            raise InputError(f"--dask: cannot reach the scheduler at {address} ({e})") from e
    else:
        raise InputError(f"--dask: expected local or tcp://HOST:PORT, got {address!r}")
    client.run(_init_worker)
    return client, cluster
