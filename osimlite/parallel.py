"""Run independent tasks in parallel: in this process, on local worker processes, or on a
Dask distributed cluster (``scheduler=``), one task per item, results as they complete.

This is the one place osimlite talks to Dask; the report (one task per IK run) uses it and
any other batch tool (e.g. a refinement per subject) can::

    from osimlite.parallel import imap_unordered
    for i, value, error in imap_unordered(solve_one, items, scheduler="tcp://head:8786"):
        ...

Dask is optional (``pip install 'osimlite[dask]'``): without ``scheduler`` nothing of it is
imported. Tasks and their arguments are pickled (``cloudpickle`` on Dask), so ``fn`` must be
importable on the workers (a module-level function of an installed osimlite of the same
version) and every path it opens must exist on the workers (a shared filesystem). Results
come back through the scheduler; the caller decides what to keep (the report caches them on
its own filesystem).
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from typing import Any

from .errors import OsimliteError

__all__ = ["DASK_EXTRA", "SchedulerError", "default_jobs", "imap_unordered", "scheduler_client"]

#: The pip extra that installs the Dask client.
DASK_EXTRA = "dask"


class SchedulerError(OsimliteError):
    """Dask is not installed, or the scheduler cannot be reached."""


def default_jobs() -> int:
    """Cores available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _distributed():
    try:
        import distributed
    except ImportError:
        raise SchedulerError("running on a Dask cluster needs the 'distributed' package, which is not "
                             f"installed; install it with: pip install 'osimlite[{DASK_EXTRA}]'") from None
    return distributed


@contextmanager
def scheduler_client(scheduler, timeout: float = 30.0):
    """A ``distributed.Client`` for ``scheduler``: an address string (``tcp://host:8786``,
    also a path to a scheduler file ending in ``.json``), a cluster object (``LocalCluster``,
    dask-jobqueue's ``SLURMCluster`` …) or a ``Client`` (used as is, not closed). Clients
    made here are closed on exit. Raises :class:`SchedulerError` naming the address when Dask
    is missing or the scheduler does not answer within ``timeout`` s."""
    distributed = _distributed()
    if isinstance(scheduler, distributed.Client):
        yield scheduler
        return
    try:
        if isinstance(scheduler, (str, os.PathLike)):
            s = os.fspath(scheduler)
            if s.endswith(".json"):
                client = distributed.Client(scheduler_file=s, timeout=timeout, set_as_default=False)
            else:
                client = distributed.Client(s, timeout=timeout, set_as_default=False)
        else:
            client = distributed.Client(scheduler, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerError(f"cannot connect to the Dask scheduler {scheduler!r}: {exc}") from None
    try:
        yield client
    finally:
        client.close()


def imap_unordered(fn: Callable[..., Any], items: Sequence[tuple], *, scheduler=None, jobs: int | None = None,
                   initializer: Callable[[], None] | None = None, names: Sequence[str] | None = None,
                   on_start: Callable[[str | None], None] | None = None
                   ) -> Iterator[tuple[int, Any, BaseException | None]]:
    """Call ``fn(*items[i])`` for every i and yield ``(i, value, None)`` — or ``(i, None, exc)``
    when the call raised or its worker died — in completion order.

    ``scheduler`` None: ``jobs`` local processes (``initializer`` runs in each; ``jobs`` 1 or a
    single item: in this process, in order). Otherwise a Dask scheduler (see
    :func:`scheduler_client`): one task per item, submitted at once; ``jobs`` is ignored (the
    cluster decides). ``names`` label the Dask tasks (shown on its dashboard). ``on_start`` is
    called once the tasks are submitted, with the Dask dashboard link (or None), so that a
    caller can start its progress bar after the workers exist.
    """
    items = list(items)
    if not items:
        return
    if scheduler is None:
        jobs = default_jobs() if not jobs or jobs < 1 else int(jobs)
        if jobs == 1 or len(items) <= 1:
            if on_start is not None:
                on_start(None)
            for i, args in enumerate(items):
                try:
                    yield i, fn(*args), None
                except Exception as exc:  # reported to the caller per item
                    yield i, None, exc
            return
        with ProcessPoolExecutor(max_workers=min(jobs, len(items)), initializer=initializer) as pool:
            futs = {pool.submit(fn, *args): i for i, args in enumerate(items)}
            if on_start is not None:
                on_start(None)
            for fut in as_completed(futs):
                try:
                    yield futs[fut], fut.result(), None
                except Exception as exc:  # the task raised, or its worker died
                    yield futs[fut], None, exc
        return
    distributed = _distributed()
    with scheduler_client(scheduler) as client, client.as_current():
        import uuid
        tag = uuid.uuid4().hex[:8]
        keys = [f"{(names[i] if names else fn.__name__)}-{tag}-{i}" for i in range(len(items))]
        futs = [client.submit(fn, *args, key=k, pure=False) for k, args in zip(keys, items)]
        index = {f.key: i for i, f in enumerate(futs)}
        if on_start is not None:
            on_start(getattr(client, "dashboard_link", None))
        try:
            for fut in distributed.as_completed(futs):
                i = index[fut.key]
                try:
                    yield i, fut.result(), None
                except Exception as exc:  # the task raised, or the cluster lost it
                    yield i, None, exc
                fut.release()
        finally:
            for f in futs:
                if not f.done():
                    f.cancel()
