"""Where a campaign's shards run: local processes (the default) or a Dask distributed cluster.

Both take the shards still to fly and call ``on_result(ShardResult)`` in the
calling thread as each finishes (the caller writes it to the output folder at
once, so an interrupted campaign keeps what finished). What a shard computes
depends only on ``(spec, runs)``, never on the worker, so the results are the
same whatever backend, worker count or sharding.

* ``local``: a :class:`concurrent.futures.ProcessPoolExecutor` of ``workers``
  processes (default: every core). A worker that dies (killed, out of memory)
  breaks the pool; the pool is rebuilt and the unfinished shards are
  resubmitted -- up to :data:`MAX_POOL_FAILURES` times in a row without any
  shard finishing, then the campaign stops with an error (what finished is kept).
  A worker exits when the campaign process dies, even by SIGKILL (left alone, it
  would wait for work forever: it holds the other end of the pool's queue).
* ``dask``: ``distributed`` (the optional extra ``hero-sitl[cluster]``), either a
  running scheduler (``--scheduler tcp://HOST:8786``) or a local cluster of
  ``workers`` single-threaded worker processes. The scheduler reruns the tasks
  of a worker it loses (``distributed.scheduler.allowed-failures``), and a task
  that raises is retried :data:`DASK_RETRIES` times.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from sitl.runtime.participant import BackgroundThread, UserError
from tools.campaign.runs import ShardResult, run_shard
from tools.campaign.spec import CampaignSpec

__all__ = ["BACKENDS", "run_local", "run_dask", "MAX_POOL_FAILURES", "DASK_RETRIES"]

log = logging.getLogger("sitl.campaign")

MAX_POOL_FAILURES = 3
DASK_RETRIES = 2

OnResult = Callable[[ShardResult], None]


def _exit_with_parent() -> None:
    """A local worker's initializer: exit as soon as the process that started it is gone."""
    parent = multiprocessing.parent_process()
    if parent is not None:
        BackgroundThread(lambda: (parent.join(), os._exit(1)), "parent-watch").start()


def run_local(spec: CampaignSpec, shards: dict[int, list[int]], on_result: OnResult, *,
              workers: int | None = None, scheduler: str | None = None) -> None:
    """Fly ``shards`` (index -> runs) in a pool of local processes."""
    if scheduler:
        raise UserError("--scheduler is for --backend dask")
    workers = workers or os.cpu_count() or 1
    remaining = dict(shards)
    failures = 0
    context = multiprocessing.get_context("spawn")  # no inherited threads or locks of this process
    while remaining:
        pool = ProcessPoolExecutor(max_workers=min(workers, len(remaining)), mp_context=context,
                                   initializer=_exit_with_parent)
        futures = {pool.submit(run_shard, spec, i, runs): i for i, runs in remaining.items()}
        try:
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    result = fut.result()
                    on_result(result)
                    del remaining[result.shard]
                    failures = 0
        except BrokenProcessPool:
            failures += 1
            if failures > MAX_POOL_FAILURES:
                raise RuntimeError(f"a worker process died {failures} times in a row; {len(remaining)} shards "
                                   "not flown (the finished ones are saved: run again to resume)") from None
            log.warning("a worker process died; resubmitting the %d unfinished shards", len(remaining))
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def run_dask(spec: CampaignSpec, shards: dict[int, list[int]], on_result: OnResult, *,
             workers: int | None = None, scheduler: str | None = None) -> None:
    """Fly ``shards`` on a Dask distributed cluster (a running one at ``scheduler``, else a local one)."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise UserError("--backend dask needs the optional extra: pip install 'hero-sitl[cluster]' "
                        "(the distributed package)") from None
    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as exc:  # ValueError: not an address
                raise UserError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        else:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                   processes=True, dashboard_address=None)
            client = Client(cluster)
        with client:
            futures = [client.submit(run_shard, spec, i, runs, key=f"hero-campaign-{spec.text_hash[:16]}-{i}",
                                     pure=False, retries=DASK_RETRIES)
                       for i, runs in shards.items()]
            for fut in as_completed(futures):
                on_result(fut.result())
    finally:
        if cluster is not None:
            cluster.close()


BACKENDS = {"local": run_local, "dask": run_dask}
"""Backend name -> runner."""
