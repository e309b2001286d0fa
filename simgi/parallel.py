"""Run independent, retryable tasks (frames, sequences) serially, on local worker processes or on a cluster.

One entry point, :func:`run_tasks`, hides which engine runs the work, so the dataset writer calls it the
same way for ``--workers 1``, ``--workers 8`` and ``--scheduler tcp://host:8786``:

- ``workers=1`` and no scheduler: serial, in this process (no extra dependency, easiest to debug);
- ``workers=N > 1``: a private Dask ``LocalCluster`` of ``N`` single-threaded worker *processes* on
  127.0.0.1, started for the call and shut down after it;
- ``scheduler="tcp://host:port"`` (or a ``distributed.Client``): an existing Dask cluster.

Dask distributed, not Ray nor a bare ``concurrent.futures`` pool: pure Python, per-task retries, the tasks of
a dying worker rescheduled (a process pool breaks as a whole), and the same ``Client`` API on a laptop and a
cluster. Measurements and the comparison: docs/notes.md#parallel-engine

Contract for task functions (``fn``):

- ``fn(item)`` is a picklable *top-level* callable (``functools.partial`` of a module-level function is
  fine); ``item`` is hashable (a frame index, or ``(sequence, frame)``);
- it is deterministic per item and idempotent: it writes its outputs atomically
  (:mod:`simgi.io`) to paths that depend only on ``item``, and returns something small (checksums), so a
  task that runs twice (a worker died after writing but before reporting) overwrites the same files with
  the same bytes. The parent, not the worker, records completion: ``on_result(item, result)`` is called
  in the parent exactly once per finished item, as results arrive;
- expensive per-process state (a Mitsuba scene) is built once per worker process with
  :func:`process_cache`, keyed e.g. by the scene config's hash.

Two ways for a frame task to hand over its output, both safe against re-execution:

- the task writes its files atomically itself and returns their sha256 (needs a filesystem shared by
  the workers and the parent, as on one machine or a cluster with NFS);
- the task returns the encoded files (``{relative path: bytes}``, a few MB per frame) and the parent
  writes them in ``on_result`` (no shared filesystem needed; keep frames under Dask's 50 MB message
  limit).

Sketch for many sequences: ``items = [(s, i) for s, cfg in enumerate(configs) for i in range(n[s])]`` and
``fn = functools.partial(render_one, configs=[c.to_dict() for c in configs], out=...)`` where
``render_one((s, i), ...)`` gets its renderer from ``process_cache(("renderer", hash_of_config_s), ...)``.
Workers must render with the same Mitsuba variant as the parent, else their bytes differ: resolve it
once in the parent (``simgi.mitsuba.choose_variant("auto").variant``), pass it explicitly
(``render.variant``) and compare ``Renderer.variant`` with the manifest's. (A process that imports
``mitsuba`` before :mod:`simgi.mitsuba` can only use ``scalar_rgb``; fresh workers would pick llvm.)

Worker processes are *spawned* (not forked: Mitsuba/LLVM state must not be copied), so a script that
calls ``run_tasks(workers=N > 1)`` needs the usual ``if __name__ == "__main__":`` guard; the ``simgi``
command has it. Dask is imported only when a pool or a cluster is used.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import logging
import os
import re
import sys
import threading
import time
import uuid
from collections.abc import Callable, Hashable, Iterable, Iterator
from typing import Any

from simgi.errors import ConfigError, DatasetError

#: Exceptions of a task that are a mistake in the input (re-raised, never retried): not a flaky worker.
INPUT_ERRORS = (ConfigError, DatasetError)

#: Seconds to wait for a local cluster's workers, or for a connection to an existing scheduler.
START_TIMEOUT_S = 60.0
#: Default number of retries of a failed task (exception raised, or its worker died).
DEFAULT_RETRIES = 2
#: Seconds to fetch one finished task's result from its worker.
FETCH_TIMEOUT_S = 30.0
#: Fetch attempts of one result (lost with its worker, then recomputed) before the task counts as failed.
MAX_FETCH_FAILURES = 20
#: Pause (seconds) before waiting again on a task whose result was lost.
FETCH_RETRY_DELAY_S = 0.2

log = logging.getLogger(__name__)

_ADDRESS_RE = re.compile(r"^(tcp|tls|inproc|ws|wss|ucx)://[^\s:/]+(:\d+)?/?$")


class TasksFailed(RuntimeError):
    """Some tasks failed even after their retries; the others completed and were reported.

    Attributes
    ----------
    failed : dict
        ``item -> exception`` of every task that did not complete.
    results : dict
        ``item -> result`` of every task that did complete (also passed to ``on_result``).
    """

    def __init__(self, failed: dict, results: dict):
        self.failed, self.results = failed, results
        first_item, first_exc = next(iter(failed.items()))
        super().__init__(f"{len(failed)} of {len(failed) + len(results)} tasks failed after retries "
                         f"(first: item {first_item!r}: {type(first_exc).__name__}: {first_exc})")


# --------------------------------------------------------------------------------------------------------
# per-process cache (one Mitsuba scene per worker process)

_CACHE: collections.OrderedDict[Hashable, Any] = collections.OrderedDict()
_CACHE_LOCK = threading.RLock()


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS has one, else the CPU count), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def process_cache(key: Hashable, factory: Callable[[], Any], *, maxsize: int = 2) -> Any:
    """The object built by ``factory()`` for ``key``, built at most once per process while cached.

    Worker processes are long-lived and run many tasks: a task that needs a Mitsuba scene calls
    ``process_cache(("renderer", cfg.hash()), lambda: Renderer(Sequence(cfg)))`` and reuses it for every
    frame it renders. The ``maxsize`` most recently used entries are kept (least recently used dropped),
    so a worker that moves on to another sequence frees the previous scene.

    Parameters
    ----------
    key : hashable
        Identity of the object, e.g. ``("renderer", scene_config.hash())``.
    factory : callable
        ``factory() -> object``; called under a lock (one build at a time per process).
    maxsize : int
        Entries kept, >= 1.
    """
    with _CACHE_LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
        value = factory()
        _CACHE[key] = value
        while len(_CACHE) > max(1, int(maxsize)):
            _CACHE.popitem(last=False)
        return value


def clear_process_cache() -> None:
    """Drop every entry of this process's :func:`process_cache`."""
    with _CACHE_LOCK:
        _CACHE.clear()


# --------------------------------------------------------------------------------------------------------
# command-line options (for commands that render many frames or sequences)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--workers``, ``--scheduler`` and ``--retries`` to a command's parser."""
    g = parser.add_argument_group("parallel execution")
    g.add_argument("--workers", type=int, default=1, metavar="N",
                   help="local worker processes (1 = serial in this process; default 1)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing Dask cluster, e.g. tcp://10.0.0.5:8786 (overrides --workers)")
    g.add_argument("--retries", type=int, default=DEFAULT_RETRIES, metavar="N",
                   help=f"retries of a failed or lost task (default {DEFAULT_RETRIES})")


def options_from_args(args: argparse.Namespace) -> dict:
    """``{"workers", "scheduler", "retries"}`` from parsed :func:`add_arguments` options, validated.

    Raises
    ------
    ValueError
        ``--workers`` < 1, ``--retries`` < 0, or a malformed ``--scheduler`` address.
    """
    opts = {"workers": args.workers, "scheduler": args.scheduler, "retries": args.retries}
    _validate(opts["workers"], opts["scheduler"], opts["retries"])
    return opts


def _validate(workers: Any, scheduler: Any, retries: Any) -> None:
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers: {workers!r}: expected an integer >= 1")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"--retries: {retries!r}: expected an integer >= 0")
    if isinstance(scheduler, str) and not _ADDRESS_RE.match(scheduler):
        raise ValueError(f"--scheduler: {scheduler!r}: expected a Dask scheduler address such as "
                        "tcp://host:8786")


# --------------------------------------------------------------------------------------------------------
# engines


def _dask_config(retries: int, start_timeout: float) -> dict:
    return {
        # a task whose worker dies is rescheduled up to `retries` times, then fails with KilledWorker
        "distributed.scheduler.allowed-failures": int(retries),
        # queue large batches on the scheduler and hand a single-threaded worker one task at a time, so a
        # dying worker takes only its own task with it
        "distributed.scheduler.worker-saturation": 1.0,
        "distributed.comm.timeouts.connect": f"{start_timeout}s",
        # Dask's fixed glibc trim threshold and statistical profiler cost CPU per task and help no render
        # worker (docs/notes.md#parallel-engine)
        "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
        "distributed.worker.profile.enabled": False,
    }


@contextlib.contextmanager
def local_cluster(workers: int, *, retries: int = DEFAULT_RETRIES,
                  start_timeout: float = START_TIMEOUT_S) -> Iterator[Any]:
    """A private, quiet Dask ``LocalCluster`` on 127.0.0.1 and a ``Client`` to it; both closed on exit.

    ``workers`` single-threaded worker processes, no dashboard, logs at ERROR only. Waits at most
    ``start_timeout`` seconds for all workers, else raises ``TimeoutError`` (a broken environment fails
    instead of hanging).

    Yields
    ------
    distributed.Client
        Connected to the new cluster (``client.scheduler.address`` is its ``tcp://127.0.0.1:port``).
    """
    import dask
    from distributed import Client, LocalCluster

    environ = dict(os.environ)  # Dask's nanny exports its worker settings (OMP_NUM_THREADS...) here
    with dask.config.set(_dask_config(retries, start_timeout)):
        cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR,
                               death_timeout=start_timeout,
                               # its HTTP routes on a free port (not 8787, maybe taken by another cluster)
                               scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
        try:
            client = Client(cluster, timeout=start_timeout)
            try:
                client.wait_for_workers(int(workers), timeout=start_timeout)
                yield client
            finally:
                client.close(timeout=10)
        finally:
            cluster.close(timeout=10)
            os.environ.clear()
            os.environ.update(environ)


@contextlib.contextmanager
def _connect(scheduler: Any, start_timeout: float) -> Iterator[Any]:
    if not isinstance(scheduler, str):  # an existing distributed.Client: use it, leave it open
        yield scheduler
        return
    from distributed import Client

    try:
        client = Client(scheduler, timeout=start_timeout)
    except (OSError, TimeoutError) as e:
        raise ValueError(f"--scheduler: {scheduler!r}: cannot connect to a Dask scheduler there within "
                        f"{start_timeout:g} s ({type(e).__name__}: {e})") from e
    try:
        yield client
    finally:
        client.close(timeout=10)


def _progress_bar(total: int, progress: bool | None, desc: str):
    from tqdm.auto import tqdm

    show = sys.stderr.isatty() if progress is None else bool(progress)
    return tqdm(total=total, desc=desc, unit="task", disable=not show, leave=False)


def _run_serial(fn, items, retries, record, fail) -> None:
    for item in items:
        for attempt in range(retries + 1):
            try:
                result = fn(item)
            except INPUT_ERRORS as e:  # a mistake in the input: retrying cannot help
                fail(item, e)
                break
            except Exception as e:  # reported per item, like the distributed path
                if attempt == retries:
                    fail(item, e)
            else:
                record(item, result)
                break


def _run_dask(client, fn, items, retries, timeout, record, fail) -> None:
    """Submit every item, then fetch each result as its task finishes (robust to lost workers).

    Results live in the memory of the worker that computed them until the parent fetches them. If that
    worker dies first (killed by another task, out of memory, node lost), the scheduler recomputes the
    task elsewhere; Dask's own ``as_completed(with_results=True)`` then loses track of such a future and
    waits forever, so here completion is awaited without results and each result is fetched explicitly;
    a failed fetch puts the future back into the wait set until it completes again.
    """
    from distributed import as_completed

    name = getattr(fn, "__name__", None) or getattr(getattr(fn, "func", None), "__name__", "task")
    prefix = f"simgi-{name}-{uuid.uuid4().hex[:12]}"  # unique per call: never reuse a past run's result
    futures = {}
    for k, item in enumerate(items):
        fut = client.submit(fn, item, key=f"{prefix}-{k}", retries=retries, pure=False)
        futures[fut.key] = (item, fut)
    fetch_failures: collections.Counter = collections.Counter()
    try:
        waiting = as_completed([f for _, f in futures.values()], timeout=timeout)
        for fut in waiting:
            item = futures[fut.key][0]
            if fut.status == "finished":
                try:
                    value = fut.result(timeout=FETCH_TIMEOUT_S)
                except Exception as e:  # the result was lost with its worker before we fetched it
                    if fut.status == "error":
                        fail(item, fut.exception())
                        continue
                    fetch_failures[item] += 1
                    if fetch_failures[item] > MAX_FETCH_FAILURES:
                        fail(item, e)
                        continue
                    log.info("result of item %r lost with its worker (%s); waiting for its recomputation",
                             item, type(e).__name__)
                    time.sleep(FETCH_RETRY_DELAY_S)  # let the scheduler notice the loss and recompute
                    waiting.add(fut)
                    continue
                record(item, value)
                fut.release()
            elif fut.status in ("error", "cancelled"):
                # KilledWorker (its worker died more than allowed-failures times) arrives as an error too
                try:
                    exc = fut.exception(timeout=FETCH_TIMEOUT_S)
                except Exception as e:  # CancelledError
                    exc = e
                fail(item, exc if isinstance(exc, BaseException) else RuntimeError(repr(exc)))
                fut.release()
            else:  # "lost" / "pending": being recomputed, wait for it again
                log.info("item %r is being recomputed (%s)", item, fut.status)
                time.sleep(FETCH_RETRY_DELAY_S)
                waiting.add(fut)
    except BaseException:
        client.cancel([f for _, f in futures.values()])
        raise


def run_tasks(fn: Callable[[Any], Any], items: Iterable[Hashable], *, workers: int = 1,
              scheduler: Any = None, retries: int = DEFAULT_RETRIES,
              on_result: Callable[[Any, Any], None] | None = None, progress: bool | None = None,
              timeout: float | None = None, start_timeout: float = START_TIMEOUT_S,
              desc: str = "tasks") -> dict:
    """Run ``fn(item)`` for every item (independent tasks), serially, on local processes or a cluster.

    Parameters
    ----------
    fn : callable
        ``fn(item) -> result``; a picklable top-level callable (or ``functools.partial`` of one),
        deterministic and idempotent per item (see the module docstring). Its result should be small.
    items : iterable of hashable
        Task inputs, e.g. frame indices; must be distinct.
    workers : int
        1 = serial in this process; > 1 = that many single-threaded local worker processes (Dask
        ``LocalCluster`` on 127.0.0.1). Ignored when ``scheduler`` is given.
    scheduler : str or distributed.Client or None
        Address of an existing Dask scheduler (``"tcp://host:8786"``) or a connected ``Client``.
        Its workers run the tasks; they must be able to import ``fn``'s module.
    retries : int
        How many times a task is re-run after it raised, or after its worker died (on a cluster the
        scheduler's own ``distributed.scheduler.allowed-failures`` governs the latter).
    on_result : callable or None
        ``on_result(item, result)``, called in this process exactly once per completed item, in
        completion order, as results arrive (e.g. to update a manifest for ``--resume``).
    progress : bool or None
        Show a tqdm bar: ``None`` = only when stderr is a terminal, ``False`` = quiet.
    timeout : float or None
        Seconds to wait for all tasks (distributed engines only); ``TimeoutError`` after that.
    start_timeout : float
        Seconds to wait for the local cluster's workers or for the connection to ``scheduler``.
    desc : str
        Label of the progress bar.

    Returns
    -------
    dict
        ``item -> result`` for every item, in the order of ``items``.

    Raises
    ------
    TasksFailed
        Some tasks still failed after their retries; every other task completed and was reported.
    ValueError
        Bad ``workers``/``retries``/``scheduler`` value, or the scheduler cannot be reached, or a task
        raised one of :data:`INPUT_ERRORS` (re-raised here, after the other tasks completed; not retried
        when serial).
    ValueError
        Duplicate items.
    """
    items = list(items)
    if len(set(items)) != len(items):
        dup = next(x for x, n in collections.Counter(items).items() if n > 1)
        raise ValueError(f"run_tasks: duplicate item {dup!r}; items must be distinct")
    _validate(workers, scheduler, retries)

    if not items:
        return {}

    results: dict = {}
    failed: dict = {}
    with _progress_bar(len(items), progress, desc) as bar:

        def record(item, result):
            if item in results:  # a re-executed task reported twice: completion is recorded once
                return
            results[item] = result
            failed.pop(item, None)
            if on_result is not None:
                on_result(item, result)
            bar.update(1)

        def fail(item, exc):
            if item not in results:
                failed[item] = exc

        if scheduler is None and workers == 1:
            _run_serial(fn, items, retries, record, fail)
        elif scheduler is not None:
            with _connect(scheduler, start_timeout) as client:
                _run_dask(client, fn, items, retries, timeout, record, fail)
        else:
            with local_cluster(workers, retries=retries, start_timeout=start_timeout) as client:
                _run_dask(client, fn, items, retries, timeout, record, fail)

    ordered = {item: results[item] for item in items if item in results}
    user_errors = [failed[item] for item in items if isinstance(failed.get(item), INPUT_ERRORS)]
    if user_errors:  # the CLI prints it and exits 2; the completed tasks were reported all the same
        raise user_errors[0]
    if failed:
        raise TasksFailed({item: failed[item] for item in items if item in failed}, ordered)
    return ordered

