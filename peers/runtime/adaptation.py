"""The fusion peer's ``--adapt``: unsupervised adaptation on a background thread (rule, bounds, guard:
:mod:`edge.adaptation`).

- **Tick path** (:meth:`AdaptationWorker.tap`, called by the pipeline after each predicted tick, under the peer's
  lock): one comparison, and on the 100 ms grid one append of references (the tick's mDWT vector, its scores, the
  held visual feature and its visual term, the model id) to a bounded deque. When the worker falls behind the
  deque's oldest entries are dropped and counted (``adapt.tap_dropped``); nothing on the tick path waits.
- **Worker thread** ("adapt", nice +10 where the OS allows a thread its own priority: Linux): drains the deque
  every 50 ms, computes the EMG-only opinion of the ticks that held a visual feature (on a predictor of its own),
  offers them to the :class:`edge.adaptation.Adapter`; when an update is due it runs
  :meth:`edge.adaptation.ModelUpdater.update` (block-Cholesky update + guard). A kept model is serialized (its
  ``model_id`` is its content hash), written to ``DIR/<model_id>.npz`` and handed to the fusion peer's model
  worker as bytes: the same path as ``push-model`` (validation, :func:`edge.online_predictor.swap_compatible`,
  counters, swap between two ticks). Ticks decided by another model than the one being adapted (a swap since)
  are not used (``adapt.stale_ticks``); a model swapped in from outside (a push, a roll back) becomes the one
  adapted from then on (a new update state, built on this thread).
- **Models kept** (``DIR``, ``--adapt-dir``; default ``<model file without .npz>.adapt/`` beside ``--model``): the
  model the peer started with, every adapted model and every pushed one, as ``DIR/<model_id>.npz``, and one JSON
  line per model used in ``DIR/models.jsonl`` (model id, parent, source, wall-clock time): commands carry the
  model id, so a session replays with exactly its models; ``gazegrasp push-model DIR/<id>.npz`` rolls back to any.
"""

from __future__ import annotations

import datetime
import json
import logging
import os
import queue
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

LOG = logging.getLogger(__name__)

#: ticks waiting for the worker (references only); 600 = 60 s of the 100 ms grid
TAP_QUEUE = 600
#: how often the worker drains the tap, s
DRAIN_S = 0.05
#: the worker thread's nice increment (Linux: per thread)
WORKER_NICE = 10
#: close() waits this long for an update in progress, s
JOIN_S = 10.0


def default_dir(model_path: str | os.PathLike) -> Path:
    """``S001.npz`` -> ``S001.adapt`` beside it."""
    p = Path(model_path)
    return p.with_name((p.name[:-4] if p.name.endswith(".npz") else p.name) + ".adapt")


class ModelStore:
    """Every model the peer used, by id: ``DIR/<model_id>.npz`` (written once, atomically) and ``models.jsonl``."""

    def __init__(self, directory: str | os.PathLike) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.lock = threading.Lock()

    def keep(self, data: bytes, model_id: str, parent: str | None, source: str) -> Path:
        # imported here, not at the top: keeps start-up fast
        from sim_sources.atomic_files import atomic_write_bytes

        path = self.dir / f"{model_id}.npz"
        with self.lock:
            if not path.exists():
                atomic_write_bytes(path, data)
            line = {"model_id": model_id, "parent_model_id": parent, "source": source,
                    "utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")}
            with open(self.dir / "models.jsonl", "a") as fh:
                fh.write(json.dumps(line) + "\n")
        return path


class AdaptationWorker:
    """See the module doc. ``current()`` -> (running model, its id) (read under the peer's lock by the caller's
    function); ``submit(data, source)`` -> the swap's answer dict (blocks this worker until the model worker has
    handled it); ``predictor``: the peer's :class:`edge.online_predictor.SwappablePredictor` (its held feature and
    visual term are read on the tick path)."""

    def __init__(self, params, store: ModelStore, current: Callable[[], tuple[Any, str]],
                 submit: Callable[[bytes, str], dict], predictor, quiet: bool = False) -> None:
        self.params = params
        self.store = store
        self.current = current
        self.submit = submit
        self.predictor = predictor
        self.quiet = quiet
        self._tap: deque = deque(maxlen=TAP_QUEUE)
        self._next_t = -float("inf")
        self.tap_seen = self.tap_dropped = self.stale_ticks = self.swaps_refused = 0
        self.ready = False
        self.error = ""
        self.lineage: list[str] = []
        self.adapter = None
        self.updater = None
        self._model_id = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="adapt", daemon=True)

    def start(self) -> AdaptationWorker:
        self._thread.start()
        return self

    # ------------------------------------------------------------------ tick path
    def tap(self, t: float, feature: np.ndarray, scores: np.ndarray, fixation: int | None) -> None:
        """One predicted tick (the pipeline's ``tick_observer``): O(1), references only."""
        if t < self._next_t and t >= self._next_t - 1.0:  # not on the 100 ms grid (a clock step back restarts it)
            return
        self._next_t = t + self.params.step_s - 1e-6
        if not self.ready:
            return
        if len(self._tap) == self._tap.maxlen:
            self.tap_dropped += 1
        p = self.predictor
        held = p.held_feature if fixation is not None else None
        self._tap.append((t, feature, scores, held, p.visual_scores if held is not None else None, p.model))
        self.tap_seen += 1

    # ------------------------------------------------------------------ worker
    def _run(self) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WORKER_NICE)
        except (OSError, AttributeError):  # not Linux, or not allowed: the work still stays off the tick thread
            pass
        try:
            self._rebase(*self.current())
            self.ready = True
        except Exception as exc:  # a model that cannot be adapted: reported in health, the peer goes on
            self.error = f"cannot adapt the model: {exc}"[:300]
            LOG.warning(f"fusion: {self.error}")
            return
        while not self._stop.wait(DRAIN_S):
            try:
                self._step()
            except Exception as exc:  # a bug here must not stop the peer: reported, adaptation goes on
                self.error = f"{type(exc).__name__}: {exc}"[:300]
                LOG.warning(f"fusion: adaptation step failed: {exc!r}")

    def _rebase(self, model, model_id: str) -> None:
        # imported here, not at the top: keeps start-up fast
        from edge.adaptation import Adapter, ModelUpdater
        from edge.online_predictor import OnlinePredictor

        counters = self.adapter.counters if self.adapter is not None else None
        if self.updater is None:
            self.updater = ModelUpdater(model, self.params)
        else:
            self.updater.rebase(model)
        self.adapter = Adapter(self.params, model.class_ids)
        if counters is not None:
            self.adapter.counters = counters  # the session's counts go on; rows of the old model are dropped
        self.emg_only = OnlinePredictor(model)
        self._model_id = model_id
        self._model = model
        self.lineage = [*(model.info.get("lineage") or []), model_id]

    def _step(self) -> None:
        model, model_id = self.current()
        if model_id != self._model_id:  # swapped from outside: adapt that model from now on
            self._rebase(model, model_id)
        while self._tap:
            t, feature, scores, held, cnn, tick_model = self._tap.popleft()
            if tick_model is not self._model:
                self.stale_ticks += 1
                continue
            emg = scores if held is None else self.emg_only.emg_only_scores(feature[None])[0]
            self.adapter.offer(t, feature, held, emg, cnn)
        if not self.adapter.ready():
            return
        outcome = self.updater.update(self.adapter.take())
        if not outcome.accepted:
            if not self.quiet:
                LOG.warning(f"fusion: adaptation update refused: {outcome.reason}")
            return
        # imported here, not at the top: keeps start-up fast
        from edge.model_io import model_bytes
        from edge.online_predictor import OnlinePredictor

        data = model_bytes(outcome.model)  # sets model_id: the content hash
        new_id = str(outcome.model.info["model_id"])
        self.store.keep(data, new_id, model_id, "adaptation")
        answer = self.submit(data, f"adapted model {new_id}")
        if answer.get("accepted"):
            self._model_id, self._model = new_id, self.current()[0]
            self.emg_only = OnlinePredictor(self._model)
            self.lineage = [*self.lineage, new_id]
            if not self.quiet:
                LOG.info(f"fusion: adapted model {new_id} in use ({outcome.rows} rows, held-back accuracy "
                         f"{outcome.guard.old:.1f} -> {outcome.guard.new:.1f} %)")
        else:  # the swap path refused it (should not happen: same front end): adapt the running model again
            self.swaps_refused += 1
            self.updater.rebase(self.current()[0])

    # ------------------------------------------------------------------ health and close
    def health(self) -> tuple[dict[str, int], dict[str, float], dict[str, Any]]:
        """(counters, rates, message fields) for the peer's health."""
        counters = {"adapt.tap_seen": self.tap_seen, "adapt.tap_dropped": self.tap_dropped,
                    "adapt.stale_ticks": self.stale_ticks, "adapt.swaps_refused": self.swaps_refused}
        rates: dict[str, float] = {}
        text: dict[str, Any] = {"source": self.params.source, "ready": self.ready, "lineage": list(self.lineage)}
        if self.error:
            text["error"] = self.error
        a, u = self.adapter, self.updater
        if a is not None:
            s = a.snapshot()
            for k in ("offered", "accepted", "no_label", "refused_rate", "refused_flood", "pending", "taken"):
                counters[f"adapt.{k}"] = int(s[k])
        if u is not None:
            s = u.snapshot()
            for k in ("updates", "refused_by_guard", "update_errors", "rows_added"):
                counters[f"adapt.{k}"] = int(s[k])
            if s["last_update_s"] is not None:
                rates["adapt.last_update_s"] = float(s["last_update_s"])
            if s["guard"]["accuracy"] == s["guard"]["accuracy"]:  # not NaN
                rates["adapt.guard_accuracy_pct"] = float(s["guard"]["accuracy"])
            text["last_reason"] = s["last_reason"]
            text["guard_set"] = s["guard"]["set"]
        return counters, rates, text

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=JOIN_S)


class AdaptedJob:
    """An adapted model's bytes queued to the fusion peer's model worker (the push-model path); ``answer`` gets
    the swap's reply."""

    def __init__(self, data: bytes, source: str) -> None:
        self.data, self.source = data, source
        self.answer: queue.Queue = queue.Queue(maxsize=1)

    def read(self) -> bytes:
        return self.data


def wait_answer(job: AdaptedJob, timeout_s: float = 60.0) -> dict:
    try:
        return job.answer.get(timeout=timeout_s)
    except queue.Empty:
        return {"accepted": False, "reason": f"the model worker did not answer within {timeout_s:g} s"}

