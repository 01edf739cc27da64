"""The driver loop of ``gazegrasp evaluate``: submit jobs, store results, rerun lost ones, report failures.

:func:`run_jobs` takes the prepare jobs of every (variant, subject) and an executor
(:mod:`peers.evaluation.exec`). Stored jobs are reused (a rerun resumes); a prepare job, when done, releases
the split jobs of every variant waiting for it. A job whose worker died (``BrokenProcessPool``, Dask's
``KilledWorker``) is resubmitted up to ``max_retries`` times; a job that reports a failure (a broken or
missing subject) is not retried and its (variant, subject) is reported failed with the reason. One tqdm bar
counts all jobs (done / total, ETA) on a terminal only.
"""

from __future__ import annotations

import sys
from collections import Counter, deque
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field, replace
from pathlib import Path

from peers.evaluation.jobs import (
    PrepareJob,
    SplitJob,
    load_prepare_meta,
    load_split,
    prepare_memory_bytes,
    run_job,
    split_memory_bytes,
)


@dataclass
class Unit:
    """One (variant, subject): its prepare job, the variant's TrainParams, and what became of it."""

    variant: str
    subject: str
    prepare: PrepareJob
    params: object
    splits: list[SplitJob] = field(default_factory=list)
    meta: dict | None = None
    error: str | None = None
    done: set[int] = field(default_factory=set)

    @property
    def finished(self) -> bool:
        return self.error is None and self.meta is not None and len(self.done) == len(self.splits)


@dataclass
class RunStats:
    total: int = 0
    run: int = 0
    reused: int = 0
    failed: int = 0
    retried: int = 0


def run_jobs(units: list[Unit], executor, threads: int, progress: bool = True, max_retries: int = 3,
             on_unit_done: Callable[[Unit], None] | None = None) -> RunStats:
    """Run every unit's jobs on ``executor``; fills ``unit.meta`` / ``unit.done`` / ``unit.error``."""
    from tqdm import tqdm

    stats = RunStats()
    by_prepare: dict[str, list[Unit]] = {}
    prepares: dict[str, PrepareJob] = {}
    for u in units:
        u.prepare = replace(u.prepare, threads=threads)
        by_prepare.setdefault(u.prepare.key, []).append(u)
        prepares[u.prepare.key] = u.prepare
    queue: deque = deque()
    split_owners: dict[str, list[Unit]] = {}
    bar = tqdm(total=0, desc="evaluate jobs", unit="job", file=sys.stderr,
               disable=not (progress and sys.stderr.isatty()))

    def count(n: int = 1, reused: bool = False) -> None:
        stats.total += n
        bar.total = stats.total
        if reused:
            stats.reused += n
            bar.update(n)
        else:
            bar.refresh()

    def fail(owners: list[Unit], reason: str) -> None:
        for u in owners:
            if u.error is None:
                u.error = reason
                if on_unit_done:
                    on_unit_done(u)

    def release_splits(key: str, meta: dict) -> None:
        for u in by_prepare[key]:
            u.meta = meta
            u.splits = [SplitJob(u.prepare, r, u.params, threads) for r in meta["repetitions"]]
            if len(meta["repetitions"]) < 3:
                fail([u], f"the protocol needs >= 3 repetitions, the subject has {meta['repetitions']}")
                continue
            for sj in u.splits:
                if sj.key in split_owners:  # the same split in another variant with identical settings
                    split_owners[sj.key].append(u)
                    if load_split(sj.path) is not None:
                        u.done.add(sj.test_repetition)
                    continue
                split_owners[sj.key] = [u]
                if load_split(sj.path) is not None:
                    count(reused=True)
                    u.done.add(sj.test_repetition)
                else:
                    count()
                    queue.append(sj)
            if u.finished and on_unit_done:
                on_unit_done(u)

    todo = []
    for key, job in prepares.items():
        meta = load_prepare_meta(job.path)
        if meta is not None:
            count(reused=True)
            release_splits(key, meta)
        else:
            count()
            todo.append(job)
    queue.extendleft(reversed(todo))  # prepares first, in subject order: they release the splits

    def estimate(job) -> int:
        if isinstance(job, PrepareJob):
            return prepare_memory_bytes(job.data, job.subject)
        meta = by_prepare[job.prepare.key][0].meta
        size = meta["split_sizes"][str(job.test_repetition)]
        return split_memory_bytes(size["n_train"], size["n_hyper"], len(meta["repetitions"]) - 1, job.params.grid)

    attempts: Counter = Counter()
    in_flight: dict = {}
    in_use = 0

    def handle(job, res: dict) -> None:
        bar.update(1)
        if res.get("ok") and not Path(res["path"]).exists():
            res = {"ok": False, "error": f"the worker stored {res['path']} but it is not visible here: --out must be"
                                         " on a filesystem every worker and this client share, at the same path"}
        if not res.get("ok"):
            stats.failed += 1
            what = "prepare" if isinstance(job, PrepareJob) else f"split r{job.test_repetition}"
            owners = by_prepare[job.key] if isinstance(job, PrepareJob) else split_owners[job.key]
            fail(owners, f"{what}: {res['error']}")
            return
        stats.run += 0 if res.get("reused") else 1
        stats.reused += 1 if res.get("reused") else 0
        if isinstance(job, PrepareJob):
            release_splits(job.key, res["meta"])
            return
        for u in split_owners[job.key]:
            u.done.add(job.test_repetition)
            if u.finished and on_unit_done:
                on_unit_done(u)

    try:
        while queue or in_flight:
            budget = executor.memory_budget
            while queue:
                job = queue[0]
                mem = estimate(job)
                if budget is not None and in_flight and in_use + mem > budget:
                    break  # wait for memory; a job alone always runs
                queue.popleft()
                in_flight[executor.submit(run_job, job, mem)] = (job, mem)
                in_use += mem
            done, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
            lost = False
            while done:
                for fut in done:
                    job, mem = in_flight.pop(fut)
                    in_use -= mem
                    try:
                        res = fut.result()
                    except Exception as exc:
                        if executor.is_lost_worker(exc) and attempts[job.key] < max_retries:
                            attempts[job.key] += 1
                            stats.retried += 1
                            queue.appendleft(job)
                            lost = True
                            continue
                        res = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                    handle(job, res)
                # a broken local pool fails all its jobs: collect them before starting a new pool
                done = wait(list(in_flight))[0] if lost and executor.kind == "local" and in_flight else set()
            if lost:
                executor.recover()
    except BaseException:
        for fut in in_flight:
            fut.cancel()
        raise
    finally:
        bar.close()
    return stats
