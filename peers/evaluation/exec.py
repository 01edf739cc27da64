"""Executors for ``gazegrasp evaluate``'s jobs: a local spawn process pool, or a Dask cluster.

Both hand out ``concurrent.futures.Future`` s (Dask's through ``client.get_executor()``), so one driver loop
(:mod:`peers.evaluation.run`) serves both. What differs is how a job's memory need is honoured:

- :class:`LocalPool`: ``ProcessPoolExecutor`` with the **spawn** start method (never fork: torch's thread pool
  and any live session do not survive a fork), ``workers`` processes (default: half the machine's CPU count,
  so 2 threads per job, see Threads below). The
  driver admits a job only while the sum of the running jobs' estimates stays within :attr:`memory_budget`
  (80 % of the memory available at start), so a big machine runs as many splits as fit and a laptop runs them
  one at a time. A pool broken by a killed worker process is restarted and its jobs resubmitted.
- :class:`DaskCluster`: a ``dask.distributed`` client (address ``tcp://HOST:8786`` or
  ``DASK_SCHEDULER_ADDRESS``). If the workers declare a ``MEM`` resource (``dask worker ... --resources
  MEM=16e9``, bytes), every job requests its estimate, clamped to the largest worker's ``MEM`` (so a job too big
  for every worker runs alone on the biggest instead of never), and the scheduler never runs more on a worker
  than its MEM. Without ``MEM`` jobs are not limited (a note says so) and Dask's own memory limits apply
  (pause at 80 %, restart at 95 % of ``--memory-limit``; a restarted worker's job is rerun by the scheduler).

Threads (BLAS/torch intra-op): a job sets ``torch.set_num_threads(threads)``. Local default: CPU count /
workers (all cores busy, no oversubscription), with half as many workers as CPUs: the jobs are dense linear
algebra on matrices far beyond the caches (a full-protocol split: 3,000^2 float64 grid-search kernels, a
20,000^2 fit), bound by memory bandwidth as much as by flops. On the 2-CPU development VM two 1-thread split
jobs at once took 410 s each where one 2-thread job took 138 s (full-protocol subject, paper grid): 1.5x the
throughput, 3x the latency, for 2 threads per job. Dask default: 1, matching Dask, which sets OMP/MKL/OpenBLAS
threads to 1 in its workers and runs ``--nthreads`` jobs per worker at once; on big nodes either run several
single-threaded worker slots (throughput: many subjects) or ``dask worker --nthreads 1`` with
``evaluate --threads N`` (one job with N BLAS threads per worker: latency of few subjects).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from peers.runtime.errors import UsageError

LOG = logging.getLogger(__name__)


def available_memory_bytes() -> int:
    """MemAvailable of /proc/meminfo (bytes); physical memory where that is unavailable."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


class LocalPool:
    """Spawn process pool; ``memory_budget`` bytes enforced by the driver (module doc)."""

    kind = "local"

    def __init__(self, workers: int | None = None, memory_fraction: float = 0.8):
        cpus = os.cpu_count() or 1
        self.workers = max(1, workers or cpus // 2)
        self.default_threads = max(1, cpus // self.workers)
        self.memory_budget = int(memory_fraction * available_memory_bytes())
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, fn, job, memory_bytes: int) -> Future:
        return self._pool.submit(fn, job)

    def is_lost_worker(self, exc: BaseException) -> bool:
        """True if ``exc`` means the process died (rerun the job), not that the job failed."""
        return isinstance(exc, BrokenProcessPool)

    def recover(self) -> None:
        """After a lost worker: a broken pool runs nothing more, so start a new one."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new_pool()

    def describe(self) -> str:
        return f"local process pool, {self.workers} workers (spawn)"

    def close(self, cancel: bool = False) -> None:
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)


class DaskCluster:
    """Jobs on a ``dask.distributed`` cluster through ``client.get_executor(resources=...)`` (module doc)."""

    kind = "dask"
    default_threads = 1
    memory_budget = None  # the scheduler enforces MEM per worker

    def __init__(self, address: str, timeout_s: float = 30.0):
        try:
            # imported here, not at the top: keeps start-up fast
            from distributed import Client
        except ImportError as exc:  # the extra is not installed
            raise UsageError("--scheduler needs dask.distributed: pip install 'gazegrasp[cluster]'") from exc
        self.address = address
        try:
            self.client = Client(address, timeout=timeout_s)
        except OSError as exc:
            raise UsageError(f"cannot connect to the Dask scheduler at {address}: {exc}") from exc
        self._executors: dict[int | None, object] = {}
        self._mem_max = self._worker_mem()
        self.workers = len(self.client.scheduler_info().get("workers", {}))
        if self._mem_max is None:
            LOG.warning("gazegrasp evaluate: the Dask workers declare no MEM resource, so jobs are not limited by "
                        "memory (start workers with --resources MEM=<bytes>)")

    def _worker_mem(self) -> float | None:
        mems = [w.get("resources", {}).get("MEM") for w in self.client.scheduler_info().get("workers", {}).values()]
        mems = [m for m in mems if m]
        return max(mems) if mems else None

    def submit(self, fn, job, memory_bytes: int) -> Future:
        mem = None if self._mem_max is None else int(min(memory_bytes, self._mem_max))
        if mem not in self._executors:
            kw = {"pure": False}
            if mem is not None:
                kw["resources"] = {"MEM": mem}
            self._executors[mem] = self.client.get_executor(**kw)
        return self._executors[mem].submit(fn, job)

    def is_lost_worker(self, exc: BaseException) -> bool:
        # the scheduler reruns a lost worker's task itself; KilledWorker means it died allowed-failures times
        # imported here, not at the top: keeps start-up fast
        from distributed.scheduler import KilledWorker

        return isinstance(exc, (KilledWorker, OSError, TimeoutError))

    def recover(self) -> None:
        pass

    def describe(self) -> str:
        return f"Dask cluster {self.address}, {self.workers} workers"

    def close(self, cancel: bool = False) -> None:
        self.client.close()


def make_executor(workers: int | None, scheduler: str | None):
    """``scheduler`` (or ``DASK_SCHEDULER_ADDRESS``) -> :class:`DaskCluster`, else :class:`LocalPool`."""
    address = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")
    return DaskCluster(address) if address else LocalPool(workers)
