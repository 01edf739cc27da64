"""The runtime the peer processes and the commands share (the peers themselves are the modules of :mod:`peers`).

Zenoh plumbing (the imperative shell around :mod:`edge.wire` / :mod:`edge.keys`; thread-safe where Zenoh
callback threads touch it):

- :mod:`~peers.runtime.session`: the Zenoh flags, :class:`~peers.runtime.session.ZenohOptions` (parsed once at
  the command boundary), ``open_session``, ``open_loopback_session``;
- :mod:`~peers.runtime.signals`: ``Shutdown`` (SIGINT/SIGTERM as an event);
- :mod:`~peers.runtime.stats`: ``StreamStats`` (per-stream counters, rejections by reason, rates);
- :mod:`~peers.runtime.receiving`: ``Receiver`` / ``subscribe_decoded``, the one subscriber path of the peers;
- :mod:`~peers.runtime.health`: ``declare_presence`` (liveliness token), ``HealthReporter`` (1 Hz health);
- :mod:`~peers.runtime.clock`: ``serve_clock``, ``ClockClient`` (LSL-style clock probes);
- :mod:`~peers.runtime.latency`: ``LatencyHistogram``.

Zenoh 1.10 notes learned here: a ``Query`` answered later from another thread must be released
(``with query: query.reply(...)``) or the querier's ``get`` waits for its timeout; declare a peer's liveliness
token after its subscribers, so "present" means "receiving". Local clock everywhere: ``time.monotonic()``
(system-wide CLOCK_MONOTONIC on Linux, so processes on one host share it).

The rest: :mod:`~peers.runtime.arguments` (argument types and checks), :mod:`~peers.runtime.errors` (one-line
errors and exit codes), :mod:`~peers.runtime.logs`, :mod:`~peers.runtime.security` (certificates, mTLS
configs), :mod:`~peers.runtime.site` (several users on one router), :mod:`~peers.runtime.supervision`
(processes on loopback) and :mod:`~peers.runtime.fleet` (the whole system on loopback),
:mod:`~peers.runtime.devices` (the device peers' shared shell), :mod:`~peers.runtime.model_files`,
:mod:`~peers.runtime.model_push`, :mod:`~peers.runtime.training`, :mod:`~peers.runtime.frontend_options`,
:mod:`~peers.runtime.demo_subject`, :mod:`~peers.runtime.bench_peers`, and the fusion peer's
:mod:`~peers.runtime.vision_worker` and :mod:`~peers.runtime.segments`.
"""
