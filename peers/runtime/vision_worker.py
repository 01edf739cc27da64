"""The fusion peer's vision worker: a thread that describes fixations while the 10 ms tick path keeps running.

Same interface as :class:`edge.vision_jobs.VirtualLatencyWorker` (``submit``, ``poll``, ``pending``, ``close``).
One job runs at a time; if fixations come faster than the CNN, only the newest waiting job is kept (the older
ones are counted in ``superseded``): the pipeline holds one feature, so describing an outdated fixation is
wasted work. Latency is measured on ``clock`` (monotonic seconds) from ``submit`` to the result being ready,
by the worker itself (so it is right whatever time base the pipeline is driven with).
torch releases the GIL inside its kernels, so the thread does not starve the tick path.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from edge.vision_jobs import DescribeFn, VisionJob, VisionResult, run_job


class ThreadVisionWorker:
    def __init__(self, describe: DescribeFn, clock: Callable[[], float] = time.monotonic) -> None:
        self.describe = describe
        self.clock = clock
        self.superseded = 0
        self.cpu_s = 0.0  # CPU time spent in this thread (decode, segmentation, CNN with 1 torch thread)
        self.current: VisionJob | None = None  # the job being described (read by ``describe`` in this thread)
        self._cv = threading.Condition()
        self._job: tuple[VisionJob, float] | None = None
        self._busy = False
        self._results: list[VisionResult] = []
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="vision-worker", daemon=True)
        self._thread.start()

    @property
    def pending(self) -> int:
        """Jobs waiting or running."""
        with self._cv:
            return int(self._job is not None) + int(self._busy)

    def submit(self, job: VisionJob) -> None:
        with self._cv:
            if self._job is not None:
                self.superseded += 1
            self._job = (job, self.clock())
            self._cv.notify()

    def poll(self, t: float = 0.0) -> list[VisionResult]:
        """Finished results (``t`` is ignored: real time decides)."""
        with self._cv:
            out, self._results = self._results, []
        return out

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._job is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                (job, submitted), self._job, self._busy = self._job, None, True
            c0, cpu0 = time.perf_counter(), time.thread_time()
            self.current = job
            feature, error = run_job(job, self.describe)
            self.current = None
            compute = time.perf_counter() - c0
            cpu = time.thread_time() - cpu0
            ready = self.clock()
            with self._cv:
                self._busy = False
                self.cpu_s += cpu
                self._results.append(VisionResult(job.fixation_id, job.t, feature, ready - submitted, compute,
                                                  job.epoch, error, ready))

    def close(self, timeout: float = 5.0) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(timeout)
