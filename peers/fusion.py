"""``gazegrasp fusion --model MODEL``: the paper's pipeline online on the compute unit.

Subscribes to one user's armband EMG, glasses gaze and scene frames (``--frames stream``; or ``--frames query``:
only a fixation's frame is fetched from the glasses' frame queryable, off the tick path), probes both devices'
clocks (LSL-style, :class:`peers.runtime.clock.ClockClient`) and maps every sample onto this machine's monotonic clock,
and runs :class:`edge.pipeline.FusionPipeline`: front end (filter, onsets, gaze volatility, fixations, mDWT
every 10 ms), CNN feature of each fixation in a worker thread, multi-cue KRLS prediction, majority vote.

Publishes (keys of :mod:`edge.keys`):
- ``P/U/fusion/grasp``: a :class:`edge.wire.GraspCommand` for every 10 ms EMG step (``cues`` = the cues that
  decided: ``["emg", "cnn"]``, ``["emg"]`` when no visual feature is held or the glasses are stale, ``[]`` for
  a safe command repeating the last grasp while the armband is stale); ``source_t``: ``emg`` = device time of
  the window's last sample, ``local`` = the same on this machine's monotonic clock (for end-to-end latency);
- ``P/U/fusion/fixation``: every detected fixation;
- ``P/U/fusion/clock``: clock-probe queryable (this machine's monotonic clock), so the actuator can age commands;
- ``P/U/fusion/health`` at 1 Hz and on every alert: status ("ok", "degraded" when a stream is stale),
  counters (per-stream accepted/rejected by reason, commands, fixations, vision jobs, queue depths) and rates
  (stream rates Hz, lateness ms, clock offsets ms, vision latency ms, tick-to-command ms p50/p99); message
  = the mode, cues and last alert.

Samples from a device whose clock has not been probed yet are held back until its first burst (probes every
0.25 s until then, every 2 s after): mapping them with a guessed offset would misalign them; held samples
older than the stale-stream time by then are dropped and counted (``clock_unsynced``).
A device that leaves and comes back (its presence token deleted, then declared again: a restart or reboot,
which may bring another clock) has its clock re-measured before any of its new samples is mapped; they are held
meanwhile (one probe round trip), and ``clock_resync.<device>`` counts it in the health.
``--no-clock-sync`` trusts device times as local ones.

Live model swap (no restart, no gap in commands): ``P/U/fusion/model`` is a queryable taking a model file's bytes
(``gazegrasp push-model MODEL.npz``); ``--model-watch`` reloads the ``--model`` file when it is replaced (checked
every ``--model-watch-interval`` s). The new model is validated (:func:`edge.model_io.load_model_bytes`: format,
shapes, finiteness, content hash) and checked against the running one
(:func:`edge.online_predictor.swap_compatible`: same EMG rate, channels, feature settings, backbone); its
predictor is built and warmed up on a worker thread, then swapped in between two ticks (one assignment under the
pipeline lock; the held visual feature carries over). The reply is JSON ``{"accepted": true, "model_id": ...}``
or ``{"accepted": false, "reason": ..., "model_id": <the one still in use>}``; counters ``model.accepted`` /
``model.refused`` (and ``model_id`` in the health message). Every command carries the ``model_id`` in use.
Unsupervised adaptation (``--adapt vision|confidence``, ``--adapt-opt KEY=VALUE``, ``--adapt-dir DIR``): a tap on
the tick path hands every 100 ms tick to a background thread (:mod:`peers.runtime.adaptation`) that pseudo-labels,
updates and guards (:mod:`edge.adaptation`); a kept model comes back through the model-swap worker above, so
it is validated and counted like a pushed one and commands carry its new ``model_id``. Every model used is kept
as ``DIR/<model_id>.npz``; the health's ``adapt.*`` counters and its message's ``adapt`` field report it.
``--json`` prints a summary on exit (commands,
fixations, rejected, tick-to-command latency, CPU use with the vision worker's CPU time reported separately).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import queue
import resource
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from edge import wire
from edge.cue_names import CNN
from edge.event_messages import fixation_message, grasp_message
from edge.keys import Keys
from edge.majority_vote import MajorityVoteParams
from edge.pipeline import EMG, FRAMES, GAZE, FusionPipeline, PipelineEvents, PipelineParams
from peers.runtime.adaptation import AdaptedJob, wait_answer
from peers.runtime.clock import ClockClient, serve_clock
from peers.runtime.errors import UsageError
from peers.runtime.health import declare_presence
from peers.runtime.latency import LatencyHistogram
from peers.runtime.receiving import Received, subscribe_decoded
from peers.runtime.segments import SegmentPublisher
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session
from peers.runtime.signals import Shutdown
from peers.runtime.stats import StreamStats

LOG = logging.getLogger(__name__)

now = time.monotonic

#: the main loop's period, s: bounded-wait releases and safe commands are due at 10 ms ticks, so a 2 ms poll
#: keeps them within a fifth of a tick without spinning
RELEASE_LOOP_S = 0.002
#: health period, s (the monitor and the dashboard show 1 Hz rates)
HEALTH_PERIOD_S = 1.0
#: clock probe period once a device's first burst has answered, s (LSL's 2 s: the offset drifts slowly)
CLOCK_PROBE_SYNCED_S = 2.0
#: messages held while a device's clock is unknown; beyond that (a device that never answers probes) the
#: oldest are dropped and counted: 5000 is ~50 s of 10 ms EMG chunks, far past the stale-stream time
HELD_MAX = 5000
#: a frame query waits this long, s: longer than a JPEG round trip on a LAN, shorter than a fixation's use
FRAME_QUERY_TIMEOUT_S = 1.0
#: warm-up input: a frame this size (pixels) and this much dummy EMG (s) at the model's rate, or at the
#: armband's 2 kHz x 12 channels when the model does not say; 30 gaze samples at 100 Hz (the glasses' rate)
WARM_UP_FRAME_PX = 64
WARM_UP_EMG_S = 0.3
WARM_UP_EMG_FS = 2000.0
WARM_UP_CHANNELS = 12
WARM_UP_GAZE_SAMPLES, WARM_UP_GAZE_FS = 30, 100.0
#: how long close() waits for the model-swap worker to finish a model it is reading, s
MODEL_WORKER_JOIN_S = 5.0
#: Python's GIL switch interval in the peer, s (default 5 ms): see main()
SWITCH_INTERVAL_S = 0.001


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    parser.add_argument("--model", required=True, help="trained model file (.npz, gazegrasp train)")
    parser.add_argument("--model-watch", action="store_true",
                        help="reload --model when the file is replaced (no restart, no gap in commands)")
    parser.add_argument("--model-watch-interval", type=float, default=1.0, help="seconds between checks")
    parser.add_argument("--frames", choices=["stream", "query"], default="query",
                        help="scene frames: subscribe to the 25 Hz stream, or query the fixation's frame (default)")
    parser.add_argument("--vote-k", type=int, default=MajorityVoteParams().k,
                        help="majority vote over the last K predictions (paper: 1 3 5 11 25 50 100 150 250)")
    parser.add_argument("--max-wait-ms", type=float, default=PipelineParams().max_wait_s * 1e3,
                        help="bounded wait of EMG for the other streams (ms)")
    parser.add_argument("--stale-ms", type=float, default=PipelineParams().stale_after_s * 1e3,
                        help="a stream silent this long is stale (ms)")
    parser.add_argument("--no-vision", action="store_true", help="never run the CNN (EMG-only commands)")
    parser.add_argument("--no-clock-sync", action="store_true", help="take device times as local times")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: until a signal)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on exit")
    parser.add_argument("--quiet", action="store_true", help="no alerts on stderr")
    parser.add_argument("--latency-log", metavar="FILE", default=None,
                        help="write (publish time, EMG received -> published s, has vision) per command as .npy")
    parser.add_argument("--sign-key", metavar="PEM", default=None,
                        help="sign every grasp command with this device key (attachment; actuator --verify-cert)")
    parser.add_argument("--adapt", choices=["vision", "confidence"], default=None,
                        help="unsupervised adaptation during use: add pseudo-labelled windows (vision-confirmed, or "
                             "EMG-confident) to the model in the background, guarded (docs/sessions-and-drift.md)")
    parser.add_argument("--adapt-opt", action="append", default=[], metavar="KEY=VALUE",
                        help="adaptation parameter (edge.adaptation.AdaptationParams: margin, vision_margin, "
                             "step_s, min_rows, max_rows_per_min, max_pending, budget, guard_tolerance); repeatable")
    parser.add_argument("--adapt-dir", metavar="DIR", default=None,
                        help="keep every model used here as DIR/<model_id>.npz (default: MODEL.adapt beside --model)")


@dataclass(frozen=True)
class FusionOptions:
    """What the fusion peer runs with, built from its flags at the argparse boundary (:meth:`from_args`).

    Times in seconds. ``model_path``: the ``--model`` file (``model_watch``: reloaded when it is replaced,
    checked every ``model_watch_interval_s``); ``frames``: ``"stream"`` or ``"query"``; ``pipeline``: the
    bounded wait, stale time and majority vote; ``vision`` False: never run the CNN; ``clock_sync`` False:
    device times are taken as local ones; ``duration_s`` 0: until a signal; ``latency_log``: keep the
    per-command latency rows (written by ``main``); ``sign_key``: PEM device key signing every command."""

    keys: Keys = field(default_factory=Keys)
    model_path: str | None = None
    model_watch: bool = False
    model_watch_interval_s: float = 1.0
    frames: str = "query"
    pipeline: PipelineParams = field(default_factory=PipelineParams)
    vision: bool = True
    clock_sync: bool = True
    duration_s: float = 0.0
    quiet: bool = False
    latency_log: bool = False
    sign_key: str | None = None
    adapt: Any = None  # edge.adaptation.AdaptationParams, or None: no adaptation
    adapt_dir: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> FusionOptions:
        """From the flags of :func:`add_arguments` (UsageError on a --vote-k below 1)."""
        try:
            vote = MajorityVoteParams(args.vote_k)
        except ValueError as exc:
            raise UsageError(f"--vote-k: {exc}") from None
        adapt = _adapt_params(args)
        adapt_dir = None
        if adapt is not None:
            # imported here, not at the top: keeps start-up fast
            from peers.runtime.adaptation import default_dir

            adapt_dir = str(args.adapt_dir or default_dir(args.model))
        return cls(keys=keys_from_args(args), model_path=str(args.model), model_watch=args.model_watch,
                   model_watch_interval_s=args.model_watch_interval, frames=args.frames,
                   pipeline=PipelineParams(max_wait_s=args.max_wait_ms / 1e3, stale_after_s=args.stale_ms / 1e3,
                                           vote=vote),
                   vision=not args.no_vision, clock_sync=not args.no_clock_sync, duration_s=args.duration,
                   quiet=args.quiet, latency_log=bool(args.latency_log), sign_key=args.sign_key, adapt=adapt,
                   adapt_dir=adapt_dir)


def _adapt_params(args: argparse.Namespace):
    """``--adapt`` and ``--adapt-opt`` as :class:`edge.adaptation.AdaptationParams` (None without --adapt)."""
    if getattr(args, "adapt", None) is None:
        if getattr(args, "adapt_opt", None) or getattr(args, "adapt_dir", None):
            raise UsageError("--adapt-opt and --adapt-dir need --adapt vision|confidence")
        return None
    # imported here, not at the top: keeps start-up fast
    from edge.adaptation import AdaptationError, AdaptationParams

    opts = {}
    for item in args.adapt_opt:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--adapt-opt {item!r}: expected KEY=VALUE")
        opts[key.strip()] = value.strip()
    try:
        return AdaptationParams(source=args.adapt).with_options(opts)
    except AdaptationError as exc:
        raise UsageError(f"--adapt-opt: {exc}") from None


def _build_stages(model: Any, vision: bool, on_segment=None):
    """Predictor and the vision describe function (None when the model has no visual cue or --no-vision);
    ``on_segment(segmentation, frame_hw)`` sees every segmentation the CNN's patch was cut from."""
    # imported here, not at the top: keeps start-up fast
    import torch

    from edge.online_predictor import OnlinePredictor, SwappablePredictor

    # one intra-op thread: per-tick tensors are small (thread hand-offs cost more than they save and spin on a
    # loaded machine), and the CNN in the worker thread then has a measurable CPU time of its own
    torch.set_num_threads(1)
    predictor = SwappablePredictor(OnlinePredictor(model))
    describe = None
    if model.visual_cues and vision:
        # imported here, not at the top: keeps start-up fast
        from edge import backbones
        from sim_sources.backbone_weights import load_backbone

        backbone = load_backbone(model.backbone, num_threads=1)

        def describe(frame: np.ndarray, gaze_xy: np.ndarray) -> np.ndarray:
            feature, seg = backbones.describe_segmented(frame, gaze_xy, backbone)
            if on_segment is not None:
                on_segment(seg, frame.shape[:2])
            return feature

        blank = np.zeros((WARM_UP_FRAME_PX, WARM_UP_FRAME_PX, 3), np.uint8)
        describe(blank, np.array([0.5, 0.5]))  # warm-up: first call is slow
    return predictor, describe


def _front_end(model: Any, fs: float, n_channels: int):
    # imported here, not at the top: keeps start-up fast
    from edge.frontend import FrontEnd, config_from_json

    settings = model.feature_settings or {}
    want_c = settings.get("n_channels")
    if want_c is not None and int(want_c) != n_channels:
        raise ValueError(f"model expects {want_c} EMG channels, armband sends {n_channels}")
    # the features the model was trained on (mDWT window, wavelet, levels; notch frequency), its onset rule
    return FrontEnd(fs, n_channels, *_onset_settings(model, config_from_json(settings.get("frontend"))))


def _onset_settings(model: Any, cfg=None):
    """(FrontEndParams, RestReference | None): ``cfg`` (default :class:`edge.frontend.FrontEndParams`) with the
    model's onset rule and the user's rest level when the model carries them (``info["onset_params"]``,
    ``info["onset_reference"]``: :func:`peers.runtime.training.onset_calibration`), else ``cfg``'s rule and a
    rest level learned from the stream's first seconds."""
    # imported here, not at the top: keeps start-up fast
    from edge.frontend import FrontEndParams
    from edge.onset_rules import RestReference
    from edge.onsets import OnsetParams

    cfg = cfg or FrontEndParams()
    info = getattr(model, "info", None) or {}
    if isinstance(info.get("onset_params"), dict):
        try:
            cfg = replace(cfg, onsets=OnsetParams(**info["onset_params"]))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"model's onset parameters are invalid: {exc}") from None
    ref = None
    if isinstance(info.get("onset_reference"), dict) and cfg.onsets.referenced:
        ref = RestReference.from_dict(info["onset_reference"])  # ReferenceError (a ValueError) names the field
        if ref.rule != cfg.onsets.rule:
            ref = None
    return cfg, ref


class _Mapper:
    """Device → local time through a ClockClient (identity with --no-clock-sync)."""

    def __init__(self, client: ClockClient | None) -> None:
        self.client = client

    @property
    def ready(self) -> bool:
        return self.client is None or self.client.sync.ready

    def __call__(self, t: float) -> float:
        return float(t) if self.client is None else float(self.client.to_local(t))

    def to_device(self, t: float) -> float:
        if self.client is None:
            return float(t)
        with self.client.lock:
            return float(self.client.sync.to_device(t))

    def offset_ms(self) -> float | None:
        if self.client is None or not self.client.sync.ready:
            return None
        with self.client.lock:
            return float(self.client.sync.offset) * 1e3


class FusionPeer:
    """The shell: Zenoh callbacks decode and process messages under one lock; the main loop polls."""

    def __init__(self, session: zenoh.Session, model: Any, options: FusionOptions) -> None:
        self.options, self.session, self.model = options, session, model
        self.keys = options.keys
        self.stats = StreamStats()
        self.lock = threading.Lock()  # the pipeline and its counters: Zenoh callbacks and the main loop
        self.model_id = str(model.info.get("model_id", "")) if isinstance(model.info, dict) else ""
        self.segments = None  # SegmentPublisher, once the session's publishers exist
        self.predictor, self.describe = _build_stages(model, options.vision, self._on_segment)
        self._warm_up()
        self.worker = None
        if self.describe is not None:
            # imported here, not at the top: keeps start-up fast
            from peers.runtime.vision_worker import ThreadVisionWorker

            self.worker = ThreadVisionWorker(self.describe, clock=now)
        self.clients: dict[str, ClockClient | None] = {"armband": None, "glasses": None}
        if options.clock_sync:
            for dev in self.clients:
                # probe every 0.25 s until the first burst succeeds, then at LSL's 2 s (see _flush_held)
                self.clients[dev] = ClockClient(session, self.keys.clock(dev), stats=self.stats, interval_s=0.25,
                                                stream=f"clock.{dev}").start()
        self.maps = {"armband": _Mapper(self.clients["armband"]), "glasses": _Mapper(self.clients["glasses"])}
        self.present: dict[str, bool | None] = {dev: None for dev in self.clients}  # None: not seen yet
        self.resyncs: dict[str, int] = {dev: 0 for dev in self.clients}
        self.pipeline: FusionPipeline | None = None
        self.started = now()
        self.held: list[tuple[str, Any, float]] = []  # messages waiting for their device's first clock burst
        self.dropped: dict[str, int] = {}  # held messages dropped as too old once the clock was known
        self.t2c: deque[float] = deque(maxlen=2000)  # EMG received → command published, s (recent, health)
        self.t2c_all = LatencyHistogram()  # the same over the whole run, bounded memory (summary)
        self.t2c_log: list[tuple[float, float, float]] = []
        self.commands = self.fixations = 0
        self.last_alert = ""
        self.last_health = 0.0
        self.vision_cpu_s = 0.0
        self._fetched_t = math.nan
        self._closing = threading.Event()
        self.signer = None
        if options.sign_key:
            # imported here, not at the top: keeps start-up fast
            from peers.runtime.security import CommandSigner

            self.signer = CommandSigner(options.sign_key)
        # not express: Zenoh then batches only while the link is busy, so a lone 10 ms command goes out at once,
        # and a chunk's burst of commands (30 per 300 ms chunk) costs the tick thread ~5x less per put
        # (benchmarks/bench_publish.py)
        self.pub_grasp = session.declare_publisher(self.keys.grasp, priority=zenoh.Priority.REAL_TIME,
                                                   congestion_control=zenoh.CongestionControl.BLOCK)
        self.pub_fix = session.declare_publisher(self.keys.fixation)
        self.pub_health = session.declare_publisher(self.keys.health("fusion"))
        self.segments = SegmentPublisher(session, self.keys, self.stats)
        self.subs = [self._subscribe(self.keys.emg, wire.decode_emg, EMG),
                     self._subscribe(self.keys.gaze, wire.decode_gaze, GAZE)]
        if options.frames == "stream" and self.worker is not None:
            self.subs.append(self._subscribe(self.keys.frame, wire.decode_frame, FRAMES))
        self.subs += [session.liveliness().declare_subscriber(self.keys.alive(dev), self._presence_callback(dev),
                                                              history=True) for dev in self.clients]
        self.model_counts = {"accepted": 0, "refused": 0}
        self.model_reason = ""
        self._model_jobs: queue.Queue = queue.Queue()
        self._model_thread = threading.Thread(target=self._model_worker, name="model-swap", daemon=True)
        self._model_thread.start()
        self.subs.append(session.declare_queryable(self.keys.model, self._model_jobs.put))
        self._watch_state = _file_state(options.model_path) if options.model_watch and options.model_path else None
        self._next_watch = now()
        self.adaptation = None  # AdaptationWorker with --adapt (and its ModelStore: every model used, by id)
        if options.adapt is not None:
            self._start_adaptation(options)

    def _start_adaptation(self, options: FusionOptions) -> None:
        # imported here, not at the top: keeps start-up fast
        from peers.runtime.adaptation import AdaptationWorker, ModelStore

        store = ModelStore(options.adapt_dir)
        if options.model_path:
            with open(options.model_path, "rb") as fh:  # the file itself: the same bytes, the same id
                store.keep(fh.read(), self.model_id, self.model.info.get("parent_model_id"), "start")

        def current():
            with self.lock:
                return self.model, self.model_id

        self.adaptation = AdaptationWorker(options.adapt, store, current, self._submit_adapted, self.predictor,
                                           options.quiet).start()

    def _submit_adapted(self, data: bytes, source: str) -> dict[str, Any]:
        """An adapted model through the push-model path (the model-swap worker); its answer."""
        job = AdaptedJob(data, source)
        self._model_jobs.put(job)
        return wait_answer(job)

    # ------------------------------------------------------------------ live model swap
    def swap_model(self, data: bytes, source: str) -> dict[str, Any]:
        """Validate a model file's bytes and swap it in (see the module docstring); returns the answer."""
        # imported here, not at the top: keeps start-up fast
        from edge.model_io import ModelError, load_model_bytes
        from edge.online_predictor import swap_compatible

        try:
            model = load_model_bytes(data, source)
            why = swap_compatible(self.model, model)
            if why is not None:
                raise ModelError(f"{source}: {why}")
            prepared = self.predictor.prepare(model)
        except Exception as exc:  # ModelError, or anything a malformed model triggers: refused, never fatal
            with self.lock:
                self.model_counts["refused"] += 1
                self.model_reason = str(exc)[:300]
            if not self.options.quiet:
                LOG.warning(f"fusion: model refused: {exc}")
            return {"accepted": False, "reason": str(exc), "model_id": self.model_id}
        if self.adaptation is not None and not source.startswith("adapted model"):  # kept by id (adapted: already)
            try:
                self.adaptation.store.keep(data, str(model.info.get("model_id", "")),
                                           model.info.get("parent_model_id"), source)
            except OSError as exc:  # a full disk must not refuse a model: warned, the swap goes on
                LOG.warning(f"fusion: cannot keep model {model.info.get('model_id')}: {exc}")
        with self.lock:  # between two ticks: the next command uses the new model
            self.predictor.swap(prepared)
            self.model = model
            self.model_id = str(model.info.get("model_id", ""))
            self.model_counts["accepted"] += 1
            self.last_alert = f"model {self.model_id} loaded"
        if not self.options.quiet:
            LOG.info(f"fusion: model {self.model_id} accepted from {source}")
        return {"accepted": True, "model_id": self.model_id}

    def _model_worker(self) -> None:
        """Model pushes are handled here, never in Zenoh's callback threads (that would delay EMG delivery)."""
        while True:
            query = self._model_jobs.get()
            if query is None:
                return
            if isinstance(query, _FileJob):
                data = query.read()
                if data:
                    self.swap_model(data, query.path)
                continue
            if isinstance(query, AdaptedJob):  # an adapted model: the same validation and swap as a push
                query.answer.put(self.swap_model(query.read(), query.source))
                continue
            with query:  # released after replying, so the pusher's get() returns at once
                try:
                    data = query.payload.to_bytes() if query.payload is not None else b""
                    answer = self.swap_model(data, "pushed model") if data else \
                        {"accepted": False, "reason": "empty payload: send the model file's bytes",
                         "model_id": self.model_id}
                    if not data:
                        with self.lock:
                            self.model_counts["refused"] += 1
                    query.reply(self.keys.model, json.dumps(answer).encode())
                except Exception as exc:  # the querier gets an error, the peer goes on
                    LOG.warning(f"fusion: model query failed: {exc!r}")

    def _check_model_file(self) -> None:
        """--model-watch: swap in the --model file when its (mtime, size, inode) changed since the last try."""
        if self._watch_state is None or now() < self._next_watch:
            return
        self._next_watch = now() + self.options.model_watch_interval_s
        state = _file_state(self.options.model_path)
        if state is None or state == self._watch_state:
            return
        self._watch_state = state
        self._model_jobs.put(_FileJob(str(self.options.model_path)))  # read on the worker, not on this release loop

    def _presence_callback(self, device: str):
        def callback(sample: zenoh.Sample) -> None:
            """A device that leaves and comes back (restart, reboot) may bring another clock: its offset is
            re-measured before any of its new samples are mapped (they are held meanwhile)."""
            here = sample.kind == zenoh.SampleKind.PUT
            with self.lock:
                returned = here and self.present[device] is False
                self.present[device] = here
                client = self.clients[device]
                if returned and client is not None:
                    client.resync()
                    self.resyncs[device] += 1
                    self.last_alert = f"{device} returned: clock re-synced"
                if not self.options.quiet:
                    LOG.info(f"fusion: {device} {'present' if here else 'left'}")

        return callback

    def _warm_up(self) -> None:
        """Import and run the front end and predictor once on dummy data before the peer announces itself, so
        the first real chunks do not pay for imports and first-call allocations (hundreds of ms)."""
        settings = self.model.feature_settings or {}
        fs = float(settings.get("emg_fs", WARM_UP_EMG_FS))
        n_ch = int(settings.get("n_channels", WARM_UP_CHANNELS))
        fe = _front_end(self.model, fs, n_ch)
        rng = np.random.default_rng(0)
        n_gaze = WARM_UP_GAZE_SAMPLES
        fe.push_gaze(np.arange(n_gaze) / WARM_UP_GAZE_FS, np.full((n_gaze, 2), 0.5), np.ones(n_gaze, bool))
        noise = 1e-5 * rng.standard_normal((int(WARM_UP_EMG_S * fs), n_ch))  # 10 uV: a resting muscle
        out = fe.push_emg(0.0, noise.astype(np.float32))
        for f in np.asarray(out.features)[:3]:
            self.predictor.predict(f)
        self.predictor.set_visual(None)

    def _subscribe(self, key: str, decoder, stream: str):
        """Decoded, counted by :class:`peers.runtime.receiving.Receiver`; stamped on receipt (``rx.t``, local
        monotonic s)."""
        return subscribe_decoded(self.session, key, self.stats, self._on_message, stream=stream, decoder=decoder)

    def _on_segment(self, seg: Any, frame_hw: tuple[int, int]) -> None:
        """Vision worker thread: the described fixation's segmentation, for observers (best effort)."""
        job = getattr(getattr(self, "worker", None), "current", None)
        if self.segments is None or job is None:
            return  # the warm-up call
        frame_t = self._fetched_t if job.frame_t is None else self.maps["glasses"].to_device(job.frame_t)
        self.segments.publish(job.fixation_id, job.t, frame_t, seg, frame_hw)

    # ------------------------------------------------------------------ frames by query (worker thread)
    def fetch_frame(self, t_local: float) -> bytes | None:
        t_dev = self.maps["glasses"].to_device(t_local)
        replies = self.session.get(self.keys.frame_query,
                                   payload=wire.encode_frame_query(wire.FrameQuery(t_dev, "before")),
                                   timeout=FRAME_QUERY_TIMEOUT_S)
        for reply in replies:
            if reply.ok is not None:
                frame = wire.decode_frame(reply.ok.payload.to_bytes())
                self._fetched_t = frame.t  # (glasses clock) for the segment report
                return frame.jpeg
        return None

    # ------------------------------------------------------------------ the loop
    def _make_pipeline(self, fs: float, n_channels: int, t_start: float) -> FusionPipeline:
        clocks = {EMG: self.maps["armband"], GAZE: self.maps["glasses"], FRAMES: self.maps["glasses"]}
        pipeline = FusionPipeline(_front_end(self.model, fs, n_channels), self.predictor, self.worker, fs,
                                  n_channels, self.options.pipeline, clocks=clocks,
                                  frame_fetch=self.fetch_frame if self.options.frames == "query" else None,
                                  start=t_start)
        if self.adaptation is not None:
            pipeline.tick_observer = self.adaptation.tap
        return pipeline

    def _dispatch(self, stream: str, msg: Any, t_rx: float) -> PipelineEvents | None:
        device = "armband" if stream == EMG else "glasses"
        if not self.maps[device].ready:
            self.held.append((stream, msg, t_rx))
            if len(self.held) > HELD_MAX:  # a device that never answers probes: drop the oldest, counted
                old = self.held.pop(0)
                self.dropped[old[0]] = self.dropped.get(old[0], 0) + 1
            return None
        if stream == EMG:
            if self.pipeline is None:
                self.pipeline = self._make_pipeline(msg.fs, msg.samples.shape[1], t_rx)
            elif abs(msg.fs - self.pipeline.emg_fs) > 1e-6 * msg.fs:
                self.stats.rejected(EMG, f"EMG rate changed to {msg.fs} Hz", "fs_changed")
                return None
            return self.pipeline.push_emg(msg.t0, msg.samples, t_rx)
        if self.pipeline is None:
            return None  # before the first EMG chunk nothing can be aligned
        if stream == GAZE:
            return self.pipeline.push_gaze(msg.t, msg.xy, msg.valid, t_rx)
        return self.pipeline.push_frame(msg.t, msg.jpeg, t_rx)

    def _flush_held(self) -> None:
        """Process messages held for a device's first clock burst; those older than the stale-stream time
        are dropped (counted as ``clock_unsynced``): commands from them would be too late to be of use."""
        ready = {dev for dev, m in self.maps.items() if m.ready}
        for dev in ready:
            client = self.clients.get(dev)
            if client is not None:
                client.interval_s = CLOCK_PROBE_SYNCED_S
        if not ready:
            return
        held, self.held = self.held, []
        too_old = now() - self.options.pipeline.stale_after_s
        for h in held:
            if ("armband" if h[0] == EMG else "glasses") not in ready:
                self.held.append(h)
            elif h[2] < too_old:
                self.dropped[h[0]] = self.dropped.get(h[0], 0) + 1
            else:
                self._publish(self._dispatch(*h))

    def _on_message(self, rx: Received) -> None:
        """Process a decoded message in the Zenoh callback that delivered it, under the pipeline lock.

        No hand-off to another thread: waking a second thread and re-warming its caches cost more than the
        tick itself (a tick run right after a thread wake-up is measurably slower; ``benchmarks/bench_tick.py``).
        A failure inside the pipeline is a bug of this peer, not bad input: the Receiver counts it as a handler error
        (``handler_errors.<stream>`` in health, ``handler_errors`` in the summary), never as a rejection."""
        with self.lock:
            if self._closing.is_set():
                return
            try:
                if self.held:
                    self._flush_held()
                self._publish(self._dispatch(rx.stream, rx.msg, rx.t))
                if self.pipeline is not None and self.pipeline.tracking_pending:
                    self._publish(self.pipeline.poll(now()))  # the chunk's onsets/fixations, after its command
            except Exception as exc:
                self.last_alert = f"{rx.stream} handler error: {type(exc).__name__}"
                raise

    def run(self, shutdown: Shutdown) -> None:
        """The main thread: bounded-wait releases, safe commands, held-sample flushes and health every ~2 ms
        (messages themselves are processed in their callbacks, see :meth:`_on_message`)."""
        duration = self.options.duration_s
        deadline = self.started + duration if duration > 0 else float("inf")
        while not shutdown.requested and now() < deadline:
            shutdown.wait(RELEASE_LOOP_S)
            self._check_model_file()
            with self.lock:
                if self.held:
                    self._flush_held()
                if self.pipeline is not None:
                    self._publish(self.pipeline.poll(now()))
                if now() - self.last_health >= HEALTH_PERIOD_S:
                    self.publish_health()

    def _publish(self, ev: PipelineEvents | None) -> None:
        if ev is None:
            return
        for c in ev.commands:
            payload = wire.encode_grasp(grasp_message(c, self.model_id))
            self.pub_grasp.put(payload, attachment=self.signer.sign(payload) if self.signer else None)
            if not c.safe:
                t_pub = now()
                self.t2c.append(t_pub - c.arrival)
                self.t2c_all.add(t_pub - c.arrival)
                if self.options.latency_log:
                    self.t2c_log.append((t_pub, t_pub - c.arrival, float(CNN in c.cues)))
            self.commands += 1
        for f in ev.fixations:
            self.pub_fix.put(wire.encode_fixation(fixation_message(f)))
            self.fixations += 1
        for a in ev.alerts:
            self.last_alert = f"{a.stream} {a.kind}"
            if not self.options.quiet:
                LOG.warning(f"fusion: {a.message}")
        if ev.alerts:
            self.publish_health()

    def health_message(self) -> wire.Health:
        t = now()
        counters, rates = self.stats.health_fields()
        status, mode, cues = "ok", "waiting", []
        if self.pipeline is not None:
            h = self.pipeline.health(t)
            mode, cues = h["mode"], h["cues"]
            status = "ok" if mode == "fusion" else "degraded"
            for name, s in h["streams"].items():
                counters[f"accepted.{name}"] = int(s["accepted"])
                for reason, n in s["rejected"].items():
                    counters[f"rejected.{name}.{reason}"] = int(n)
                rates[f"{name}.sample_hz"] = float(s["rate_hz"])
                if np.isfinite(s["lateness_ms"]):
                    rates[f"{name}.lateness_ms"] = float(s["lateness_ms"])
            for name, n in h["queues"].items():
                counters[f"queue.{name}"] = int(n)
            counters.update({k: int(v) for k, v in h["counters"].items()})
            if h["vision_latency_ms"]["last"] is not None:
                rates["vision.latency_ms"] = float(h["vision_latency_ms"]["last"])
        counters["held_unsynced"] = len(self.held)
        for stream, n in self.dropped.items():
            counters[f"dropped_unsynced.{stream}"] = n
        for dev, n in self.resyncs.items():
            counters[f"clock_resync.{dev}"] = n
        for dev, m in self.maps.items():
            off = m.offset_ms()
            if off is not None:
                rates[f"clock.{dev}.offset_ms"] = off
        if self.t2c:
            lat = np.asarray(self.t2c) * 1e3
            rates["tick_to_command_ms.p50"] = float(np.percentile(lat, 50))
            rates["tick_to_command_ms.p99"] = float(np.percentile(lat, 99))
        counters["model.accepted"] = self.model_counts["accepted"]
        counters["model.refused"] = self.model_counts["refused"]
        fields = {"mode": mode, "cues": cues, "last_alert": self.last_alert, "model_id": self.model_id,
                  "model_refused": self.model_reason}
        if self.adaptation is not None:
            a_counters, a_rates, fields["adapt"] = self.adaptation.health()
            counters.update(a_counters)
            rates.update(a_rates)
        text = json.dumps(fields)
        return wire.Health("fusion", t, t - self.started, status, counters, rates, text)

    def publish_health(self) -> None:
        self.last_health = now()
        try:
            self.pub_health.put(wire.encode_health(self.health_message()))
        except Exception as exc:  # a closing session must not kill the loop
            LOG.warning(f"fusion: health publish failed: {exc!r}")

    def summary(self, wall_s: float, cpu_s: float) -> dict[str, Any]:
        p50, p99 = self.t2c_all.percentile(50), self.t2c_all.percentile(99)
        vision_cpu = self.worker.cpu_s if self.worker is not None else 0.0
        health = self.pipeline.health(now()) if self.pipeline is not None else {}
        return {"device": "fusion", "wall_s": wall_s, "commands": self.commands, "fixations": self.fixations,
                "rejected": (self.pipeline.rejected_total() if self.pipeline else 0)
                + self.stats.totals()["rejected"],
                "handler_errors": self.stats.totals()["handler_errors"],
                "tick_to_command_ms_p50": p50 * 1e3 if p50 is not None else None,
                "tick_to_command_ms_p99": p99 * 1e3 if p99 is not None else None,
                "cpu_pct": 100.0 * (cpu_s - vision_cpu) / wall_s if wall_s > 0 else None,
                "vision_cpu_pct": 100.0 * vision_cpu / wall_s if wall_s > 0 else None,
                "counters": health.get("counters", {}), "mode": health.get("mode"),
                "dropped_unsynced": dict(self.dropped),
                "rejected_by": {**{f"wire.{k}": v["rejected"] for k, v in self.stats.snapshot()["streams"].items()
                                   if v["rejected"]},
                                **{f"{name}.{reason}": n for name, st in health.get("streams", {}).items()
                                   for reason, n in st["rejected"].items()}},
                "wire_rejected_by": {f"{k}.{reason}": n for k, v in self.stats.snapshot()["streams"].items()
                                     for reason, n in v["rejected_by"].items()},
                "clock_offsets_ms": {d: m.offset_ms() for d, m in self.maps.items()},
                "model_id": self.model_id, "models": dict(self.model_counts),
                **({"adapt": self._adapt_summary()} if self.adaptation is not None else {})}

    def _adapt_summary(self) -> dict[str, Any]:
        counters, rates, text = self.adaptation.health()
        return {**{k.removeprefix("adapt."): v for k, v in {**counters, **rates}.items()}, **text,
                "dir": str(self.adaptation.store.dir)}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        if self.adaptation is not None:  # before the model worker: an adapted model may wait for its answer
            self.adaptation.close()
        self._model_jobs.put(None)
        self._model_thread.join(timeout=MODEL_WORKER_JOIN_S)
        for c in self.clients.values():
            if c is not None:
                c.stop()
        if self.worker is not None:
            self.worker.close()


def _file_state(path) -> tuple[int, int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size, st.st_ino


class _FileJob:
    """A --model-watch reload, queued to the same worker as pushed models (same validation, no reply)."""

    def __init__(self, path: str) -> None:
        self.path = path

    def read(self) -> bytes:
        try:
            with open(self.path, "rb") as fh:
                return fh.read()
        except OSError as exc:
            LOG.warning(f"fusion: cannot read {self.path}: {exc}")
            return b""


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    import faulthandler

    from peers.runtime.model_files import load_model

    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` dumps every thread's stack to stderr (hangs)
    # a Zenoh callback waiting for the GIL while the vision worker holds it gets it within 1 ms, not Python's
    # default 5 ms: the worker's segmentation is numpy-heavy and must not add milliseconds to a tick
    sys.setswitchinterval(SWITCH_INTERVAL_S)

    options = FusionOptions.from_args(args)
    if not Path(args.model).is_file():
        raise UsageError(f"{args.model}: no such model file")
    model = load_model(args.model)  # an unusable file: ModelError, one line and exit 1 (the script's data-error rule)
    if options.adapt is not None and options.adapt.source == "vision" and (not model.visual_cues or not options.vision):
        raise UsageError("--adapt vision needs a model with a visual cue and the CNN running (this model is EMG-only "
                         "or --no-vision is set): use --adapt confidence")
    with Shutdown() as shutdown, open_session(ZenohOptions.from_args(args)) as session:
        peer = FusionPeer(session, model, options)
        clock_q = serve_clock(session, peer.keys.clock("fusion"), now, peer.stats)  # for the actuator
        token = declare_presence(session, peer.keys, "fusion")  # after loading: presence = ready
        w0, c0 = now(), _cpu_s()
        try:
            peer.run(shutdown)
        finally:
            wall, cpu = now() - w0, _cpu_s() - c0
            peer._closing.set()  # callbacks still in flight return without touching the pipeline
            with peer.lock:
                peer.publish_health()
            peer.close()
            token.undeclare()
            clock_q.undeclare()
    summary = peer.summary(wall, cpu)
    if args.latency_log:
        np.save(args.latency_log, np.asarray(peer.t2c_log, np.float64).reshape(-1, 3))
    if args.json:
        print(json.dumps(summary), flush=True)
    elif not args.quiet:
        LOG.info(f"fusion: {json.dumps(summary)}")
    return 0
