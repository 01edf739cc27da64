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
    run = _JobRun(units, executor, threads, progress, max_retries, on_unit_done)
    try:
        run.queue_prepares()
        run.loop()
    finally:
        run.bar.close()
    return run.stats


class _JobRun:
    """The state of one :func:`run_jobs`: the queue, the jobs in flight and their memory, who owns each job."""

    def __init__(self, units: list[Unit], executor, threads: int, progress: bool, max_retries: int,
                 on_unit_done: Callable[[Unit], None] | None) -> None:
        # imported here, not at the top: keeps start-up fast
        from tqdm import tqdm

        self.executor, self.threads, self.max_retries, self.on_unit_done = executor, threads, max_retries, on_unit_done
        self.stats = RunStats()
        self.by_prepare: dict[str, list[Unit]] = {}
        self.prepares: dict[str, PrepareJob] = {}
        for u in units:
            u.prepare = replace(u.prepare, threads=threads)
            self.by_prepare.setdefault(u.prepare.key, []).append(u)
            self.prepares[u.prepare.key] = u.prepare
        self.queue: deque = deque()
        self.split_owners: dict[str, list[Unit]] = {}
        self.attempts: Counter = Counter()
        self.in_flight: dict = {}
        self.in_use = 0
        self.bar = tqdm(total=0, desc="evaluate jobs", unit="job", file=sys.stderr,
                        disable=not (progress and sys.stderr.isatty()))

    def _done(self, u: Unit) -> None:
        if self.on_unit_done:
            self.on_unit_done(u)

    def count(self, n: int = 1, reused: bool = False) -> None:
        self.stats.total += n
        self.bar.total = self.stats.total
        if reused:
            self.stats.reused += n
            self.bar.update(n)
        else:
            self.bar.refresh()

    def fail(self, owners: list[Unit], reason: str) -> None:
        for u in owners:
            if u.error is None:
                u.error = reason
                self._done(u)

    def release_splits(self, key: str, meta: dict) -> None:
        for u in self.by_prepare[key]:
            u.meta = meta
            u.splits = [SplitJob(u.prepare, r, u.params, self.threads) for r in meta["repetitions"]]
            if len(meta["repetitions"]) < 3:
                self.fail([u], f"the protocol needs >= 3 repetitions, the subject has {meta['repetitions']}")
                continue
            for sj in u.splits:
                if sj.key in self.split_owners:  # the same split in another variant with identical settings
                    self.split_owners[sj.key].append(u)
                    if load_split(sj.path) is not None:
                        u.done.add(sj.test_repetition)
                    continue
                self.split_owners[sj.key] = [u]
                if load_split(sj.path) is not None:
                    self.count(reused=True)
                    u.done.add(sj.test_repetition)
                else:
                    self.count()
                    self.queue.append(sj)
            if u.finished:
                self._done(u)

    def queue_prepares(self) -> None:
        todo = []
        for key, job in self.prepares.items():
            meta = load_prepare_meta(job.path)
            if meta is not None:
                self.count(reused=True)
                self.release_splits(key, meta)
            else:
                self.count()
                todo.append(job)
        self.queue.extendleft(reversed(todo))  # prepares first, in subject order: they release the splits

    def estimate(self, job) -> int:
        if isinstance(job, PrepareJob):
            return prepare_memory_bytes(job.data, job.subject)
        meta = self.by_prepare[job.prepare.key][0].meta
        size = meta["split_sizes"][str(job.test_repetition)]
        return split_memory_bytes(size["n_train"], size["n_hyper"], len(meta["repetitions"]) - 1, job.params.grid)

    def handle(self, job, res: dict) -> None:
        self.bar.update(1)
        if res.get("ok") and not Path(res["path"]).exists():
            res = {"ok": False, "error": f"the worker stored {res['path']} but it is not visible here: --out must be"
                                         " on a filesystem every worker and this client share, at the same path"}
        if not res.get("ok"):
            self.stats.failed += 1
            what = "prepare" if isinstance(job, PrepareJob) else f"split r{job.test_repetition}"
            owners = self.by_prepare[job.key] if isinstance(job, PrepareJob) else self.split_owners[job.key]
            self.fail(owners, f"{what}: {res['error']}")
            return
        self.stats.run += 0 if res.get("reused") else 1
        self.stats.reused += 1 if res.get("reused") else 0
        if isinstance(job, PrepareJob):
            self.release_splits(job.key, res["meta"])
            return
        for u in self.split_owners[job.key]:
            u.done.add(job.test_repetition)
            if u.finished:
                self._done(u)

    def submit_what_fits(self) -> None:
        budget = self.executor.memory_budget
        while self.queue:
            job = self.queue[0]
            mem = self.estimate(job)
            if budget is not None and self.in_flight and self.in_use + mem > budget:
                break  # wait for memory; a job alone always runs
            self.queue.popleft()
            self.in_flight[self.executor.submit(run_job, job, mem)] = (job, mem)
            self.in_use += mem

    def collect(self, done) -> bool:
        """Handle finished futures; whether a worker was lost (its job is queued again)."""
        lost = False
        for fut in done:
            job, mem = self.in_flight.pop(fut)
            self.in_use -= mem
            try:
                res = fut.result()
            except Exception as exc:
                if self.executor.is_lost_worker(exc) and self.attempts[job.key] < self.max_retries:
                    self.attempts[job.key] += 1
                    self.stats.retried += 1
                    self.queue.appendleft(job)
                    lost = True
                    continue
                res = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            self.handle(job, res)
        return lost

    def loop(self) -> None:
        try:
            while self.queue or self.in_flight:
                self.submit_what_fits()
                done, _ = wait(list(self.in_flight), return_when=FIRST_COMPLETED)
                lost = False
                while done:
                    lost = self.collect(done) or lost
                    # a broken local pool fails all its jobs: collect them before starting a new pool
                    done = (wait(list(self.in_flight))[0] if lost and self.executor.kind == "local" and self.in_flight
                            else set())
                if lost:
                    self.executor.recover()
        except BaseException:
            for fut in self.in_flight:
                fut.cancel()
            raise
