"""Running many independent jobs: in this process, on a local Dask cluster, or on an existing one.

One code path for every embarrassingly parallel job the commands have (rendering training pairs,
reconstructing many datasets, translating a dataset's views): a picklable module-level function
and a list of arguments go in, results come back as they finish. The ``--scheduler`` value
chooses where the jobs run::

    dask        a local Dask cluster of --workers processes (the default; `dask.distributed`)
    local       one after the other in this process, no Dask needed (debugging, --workers 1)
    ADDRESS     an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (started with
                `dask scheduler` and `dask worker ADDRESS --nthreads 1` on each machine)

Dask is an optional dependency (``pip install "mi-claygs[distributed]"``); with ``dask`` or an
address it must be importable here and, for an address, on the workers (with mi_claygs).
Every worker process runs one job at a time (``threads_per_worker=1``): a Mitsuba render already
uses the cores it is given, and two renders in one process would share one Dr.Jit state.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Sequence

#: ``--scheduler`` values that are not an address.
KINDS = ("dask", "local")
DEFAULT = "dask"


class SchedulerError(RuntimeError):
    """Dask is missing, or the cluster cannot be reached or started."""


def describe(spec: str, workers: int) -> str:
    """A short human description of where jobs run (for progress messages)."""
    if spec == "local":
        return "this process"
    if spec == "dask":
        return f"a local Dask cluster of {workers} worker process{'es' if workers > 1 else ''}"
    return f"the Dask cluster at {spec}"


def check_spec(spec: str, workers: int) -> str:
    """``spec`` if it is a kind or looks like an address; else a SchedulerError with the fix."""
    if workers < 1:
        raise SchedulerError(f"--workers {workers}: must be >= 1")
    if spec in KINDS or "://" in spec or (":" in spec and spec.rsplit(":", 1)[1].isdigit()):
        return spec
    raise SchedulerError(f"--scheduler {spec!r}: use 'dask' (a local cluster), 'local' (this "
                         f"process) or a scheduler address such as tcp://HOST:8786")


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise SchedulerError("the Dask scheduler needs dask.distributed: pip install "
                             "\"mi-claygs[distributed]\" (or --scheduler local to run the "
                             "jobs in this process)") from None
    return distributed


@contextmanager
def client(spec: str = DEFAULT, workers: int = 1, *, connect_timeout: float = 30.0) -> Iterator[Any]:
    """A ``distributed.Client`` for ``spec`` (``None`` for ``'local'``), closed on exit.

    Args:
        spec: ``'dask'``, ``'local'`` or a scheduler address (see the module docstring).
        workers: worker processes of a local cluster (ignored for an address).
        connect_timeout: seconds to wait for the scheduler at an address.

    Raises:
        SchedulerError: Dask missing, a bad spec, or an unreachable scheduler.
    """
    check_spec(spec, workers)
    if spec == "local":
        yield None
        return
    distributed = _import_distributed()
    if spec == "dask":
        # Quiet: a cluster that a command starts for itself is an implementation detail.
        import logging

        for name in ("distributed", "distributed.nanny", "distributed.scheduler",
                     "distributed.worker", "distributed.core", "distributed.http.proxy"):
            logging.getLogger(name).setLevel(logging.ERROR)
        cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                           processes=True, dashboard_address=None,
                                           silence_logs=40)
        try:
            with distributed.Client(cluster) as c:
                yield c
        finally:
            cluster.close()
        return
    try:
        c = distributed.Client(spec, timeout=connect_timeout)
    except (OSError, TimeoutError) as e:
        raise SchedulerError(f"--scheduler {spec}: cannot reach a Dask scheduler there ({e}); "
                             f"start one with `dask scheduler` and workers with `dask worker "
                             f"{spec} --nthreads 1`") from None
    try:
        yield c
    finally:
        c.close()


def run_jobs(fn: Callable[..., Any], jobs: Sequence[Any], *, spec: str = DEFAULT,
             workers: int = 1, progress: bool = True, desc: str = "jobs", unit: str = "job",
             initial: int = 0, total: int | None = None,
             on_result: Callable[[Any, Any], None] | None = None) -> list[Any]:
    """Runs ``fn(job)`` for every job and returns the results in the order of ``jobs``.

    Args:
        fn: a module-level (picklable) function of one argument.
        jobs: its arguments.
        spec, workers: where to run (:func:`client`).
        progress: a tqdm bar over finished jobs.
        desc, unit: the bar's label and unit.
        initial, total: the bar starts at ``initial`` of ``total`` (jobs finished earlier).
        on_result: called as ``on_result(job, result)`` in this process as each job finishes.

    Raises:
        The first job's exception (the jobs still running are cancelled), or SchedulerError.
    """
    from tqdm import tqdm

    results: list[Any] = [None] * len(jobs)
    bar = tqdm(total=total if total is not None else initial + len(jobs), initial=initial,
               desc=desc, unit=unit, disable=not progress)
    try:
        with client(spec, workers) as c:
            if c is None:
                for k, job in enumerate(jobs):
                    results[k] = fn(job)
                    if on_result:
                        on_result(job, results[k])
                    bar.update(1)
                return results
            import distributed

            futures = {c.submit(fn, job, pure=False): k for k, job in enumerate(jobs)}
            try:
                for fut in distributed.as_completed(futures):
                    k = futures[fut]
                    results[k] = fut.result()
                    if on_result:
                        on_result(jobs[k], results[k])
                    bar.update(1)
            except BaseException:
                c.cancel(list(futures))
                raise
            return results
    finally:
        bar.close()


def add_arguments(parser, *, workers_default: int | None = None) -> None:
    """Adds ``--scheduler`` and ``--workers`` to an argparse parser (one spelling everywhere)."""
    parser.add_argument("--scheduler", default=DEFAULT, metavar="dask|local|ADDRESS",
                        help="where the jobs run: a local Dask cluster (dask, the default), this "
                             "process (local), or an existing Dask scheduler (tcp://HOST:PORT)")
    default = workers_default if workers_default is not None else max(1, (os.cpu_count() or 1))
    parser.add_argument("--workers", type=int, default=default, metavar="K",
                        help=f"worker processes of the local Dask cluster (default: {default})")

