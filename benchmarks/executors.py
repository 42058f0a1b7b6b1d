"""Where the suite's trials run: a local process pool or a Dask distributed cluster.

A trial is ``(case, seed)``; the worker regenerates the log from the seed
(:func:`diacube.benchmarks.suite.run_trial`), so only the case, the seed, the run config and
the returned rows cross the process or network boundary.

- local: ``concurrent.futures.ProcessPoolExecutor`` with ``jobs`` spawned workers, one
  trial per worker process (``max_tasks_per_child=1``), so a speed case's peak memory is
  that trial's own;
- Dask: ``dask.distributed.Client(address)``; ``address = 'local'`` starts a
  ``LocalCluster`` of 2 worker processes (1 thread each) on the loopback interface.

A trial that raises in the worker or is lost with it is counted as failed, with its error,
in rows of its own: nothing is dropped. Results come back in the order of the trials.
"""

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed

from diacube.app.config import RunConfig
from diacube.benchmarks.suite import Case, estimator_names, run_trial
from diacube.errors import ConfigError
from diacube.progress import Progress

LOCAL_CLUSTER_WORKERS = 2
"""Worker processes of ``--scheduler local`` (this machine has 2 cores)."""


def failed_rows(case: Case, seed: int, error: str) -> list[dict]:
    """Rows of a trial that produced none (the worker raised or died)."""
    base = {"case": case.name, "scenario": case.scenario, "duration_s": case.duration_s}
    base |= {"camera": case.camera, "seed": seed, "status": "failed", "error": error}
    return [base | {"estimator": n} for n in estimator_names(case)]


class _Bar:
    """One bar for the suite: trials done and failed, time left (rich's ETA)."""

    def __init__(self, total: int):
        self.done = 0
        self.failed = 0
        self._progress = Progress(self._text(), total=total)

    def _text(self) -> str:
        return f"bench: {self.done} trials done, {self.failed} failed"

    def __enter__(self):
        self._progress.__enter__()
        return self

    def __exit__(self, *exc):
        self._progress.__exit__(*exc)

    def add(self, rows: list[dict]) -> None:
        self.done += 1
        self.failed += any(r["status"] != "ok" for r in rows)
        self._progress.describe(self._text())
        self._progress.advance()


def run_trials(
    trials: Sequence[tuple[Case, int]],
    config: RunConfig | None = None,
    *,
    jobs: int = 2,
    scheduler: str | None = None,
    on_trial: Callable[[list[dict]], None] | None = None,
) -> list[list[dict]]:
    """Run every trial; rows of each trial, in the order of ``trials``.

    Args:
        trials: (case, seed) pairs.
        config: run config handed to every estimator (default: defaults).
        jobs: local worker processes (ignored with ``scheduler``).
        scheduler: Dask scheduler address, 'local' for a LocalCluster, None for the pool.
        on_trial: called with each trial's rows as it completes (progress, logging).
    """
    config = RunConfig() if config is None else config
    if jobs < 1:
        raise ConfigError(f"must be >= 1, got {jobs}", field="--jobs")
    out: list[list[dict] | None] = [None] * len(trials)
    with _Bar(len(trials)) as bar:

        def done(i: int, rows: list[dict]) -> None:
            out[i] = rows
            bar.add(rows)
            if on_trial is not None:
                on_trial(rows)

        if scheduler is None:
            _run_local(trials, config, jobs, done)
        else:
            _run_dask(trials, config, scheduler, done)
    return out


FRONTEND_COST_FACTOR = 4.0
"""Cost of a log with rendered images through the frontend relative to a truth-fed one of
the same length (render, decode and track), for the submission order."""


def longest_first(trials: Sequence[tuple[Case, int]]) -> list[int]:
    """Indices of ``trials`` by expected cost, longest first (the log length, times
    :data:`FRONTEND_COST_FACTOR` through the frontend), so that two workers do not end with
    one long trial running alone; ties keep their order. Results keep the order of ``trials``."""

    def cost(i: int) -> float:
        case = trials[i][0]
        return case.duration_s * (FRONTEND_COST_FACTOR if case.camera == "frontend" else 1.0)

    return sorted(range(len(trials)), key=lambda i: -cost(i))


def _run_local(trials, config, jobs, done) -> None:
    with ProcessPoolExecutor(
        max_workers=min(jobs, max(1, len(trials))),
        mp_context=multiprocessing.get_context("spawn"),
        max_tasks_per_child=1,
    ) as pool:
        futures = {pool.submit(run_trial, *trials[i], config): i for i in longest_first(trials)}
        for future in as_completed(futures):
            i = futures[future]
            done(i, _rows_of(future, *trials[i]))


def _rows_of(future, case: Case, seed: int) -> list[dict]:
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001 - the worker raised or died: counted
        return failed_rows(case, seed, f"{type(exc).__name__}: {exc}".replace("\n", " "))


def _run_dask(trials, config, scheduler: str, done) -> None:
    from dask.distributed import Client, LocalCluster
    from dask.distributed import as_completed as dask_completed

    cluster = None
    try:
        if scheduler == "local":
            cluster = LocalCluster(
                n_workers=LOCAL_CLUSTER_WORKERS,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
            )
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise ConfigError(
                    f"cannot reach the Dask scheduler ({exc})", field="--scheduler"
                ) from exc
        with client:
            order = longest_first(trials)
            futures = [client.submit(run_trial, *trials[i], config, pure=False) for i in order]
            index = {f.key: i for f, i in zip(futures, order, strict=True)}
            for future in dask_completed(futures):
                i = index[future.key]
                done(i, _rows_of(future, *trials[i]))
    finally:
        if cluster is not None:
            cluster.close()
