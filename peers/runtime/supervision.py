"""Process supervision: the system's peers as separate ``gazegrasp`` processes on loopback, and a Zenoh
session watching them. Used by the commands that run the whole system (``demo``, ``bench``), the benchmarks
and the tests, so a peer is started, watched and stopped the same way everywhere.

- :func:`free_port`, :func:`wait_port`: a free TCP port on 127.0.0.1 (picked by the kernel), and waiting until
  something listens on one.
- :func:`loopback_endpoint`, :func:`loopback_flags`: explicit ``tcp/127.0.0.1:PORT`` endpoints and the
  zenoh-python example flags that keep a peer on loopback (multicast scouting off, listening on a free port).
- :func:`peer_argv`, :func:`peer_env`, :func:`spawn`: ``python -m peers.cli COMMAND ...`` with this
  interpreter, unbuffered output, and extra environment variables.
- :func:`stop_process`: SIGINT (once: a second one would interrupt the peer's own cleanup), wait, then
  optionally SIGTERM, then kill.
- :class:`Peer`: one such process, its stdout collected (JSON summaries), its stderr in a log file.
- :class:`Observer`: the supervisor's own Zenoh session: which devices are present (liveliness tokens) and each
  device's latest health message; :meth:`Observer.wait_alive` waits for peers to come up and fails early,
  with the log's tail, when one of them exits instead.
- :func:`present`, :func:`wait_present`: the same presence query on any session; :func:`wait_for`: polling.

All waits use ``time.monotonic()``; timeouts are in seconds.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, Any

import zenoh

LOG = logging.getLogger(__name__)
LOOPBACK = "127.0.0.1"
#: the module every peer process runs (the ``gazegrasp`` console script's)
PEER_MODULE = "peers.cli"
#: commands whose process dumps every thread's stack on SIGUSR1 (``faulthandler``), worth doing before a kill
STACK_DUMP_COMMANDS = frozenset({"fusion"})


# ---------------------------------------------------------------------------------------------------- ports
def free_port(host: str = LOOPBACK) -> int:
    """A TCP port on ``host`` that was free a moment ago (bound to port 0, the kernel's choice, then closed)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def wait_port(port: int, timeout: float = 10.0, host: str = LOOPBACK) -> None:
    """Return once something accepts TCP connections on ``host:port``; ``TimeoutError`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.02)
    raise TimeoutError(f"nothing listening on {host}:{port} after {timeout} s")


def loopback_endpoint(port: int) -> str:
    """``tcp/127.0.0.1:PORT``."""
    return f"tcp/{LOOPBACK}:{port}"


def loopback_flags(endpoint: str | int, mode: str = "peer") -> list[str]:
    """Zenoh flags that attach a peer to the router at ``endpoint`` (or a port on 127.0.0.1) and nothing else:
    ``-m MODE -e ENDPOINT --no-multicast-scouting``, and ``-l tcp/127.0.0.1:0`` in peer mode (a peer listens
    for the others; without ``-l`` it would listen on every interface)."""
    if isinstance(endpoint, int):
        endpoint = loopback_endpoint(endpoint)
    flags = ["-m", mode, "-e", endpoint, "--no-multicast-scouting"]
    if mode == "peer":
        flags += ["-l", f"tcp/{LOOPBACK}:0"]
    return flags


# ---------------------------------------------------------------------------------------------------- processes
def peer_argv(*argv: str) -> list[str]:
    """The command line of ``gazegrasp ARGV...`` with this interpreter (works without the console script)."""
    return [sys.executable, "-m", PEER_MODULE, *argv]


def peer_env(extra: dict[str, str] | None = None, base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment of a peer process: ``base`` (default this process's), unbuffered output (so log lines and
    JSON summaries arrive when written), then ``extra``."""
    return {**(os.environ if base is None else base), "PYTHONUNBUFFERED": "1", **(extra or {})}


def last_json(lines: str | Iterable[str]) -> dict:
    """The last line (of ``lines``, or of a text) that parses as a JSON object (a ``--json`` summary), else ``{}``."""
    for line in reversed(list(lines.splitlines() if isinstance(lines, str) else lines)):
        try:
            value = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(value, dict):
            return value
    return {}


def spawn(argv: Iterable[str], *, env: dict[str, str] | None = None, stdout: int | IO | None = subprocess.PIPE,
          stderr: int | IO | None = subprocess.PIPE, stdin: int | IO | None = None) -> subprocess.Popen:
    """Start ``gazegrasp ARGV...`` as a subprocess (text mode); ``env`` is the whole environment
    (default :func:`peer_env`)."""
    return subprocess.Popen(peer_argv(*argv), stdin=stdin, stdout=stdout, stderr=stderr, text=True,
                            env=peer_env() if env is None else env)


def stop_process(proc: subprocess.Popen, sig: int | None = signal.SIGINT, timeout: float = 10.0, *,
                 grace: float = 5.0, before_kill: Callable[[subprocess.Popen], None] | None = None) -> bool:
    """Stop ``proc``: send ``sig`` once (``None``: it was sent already), wait up to ``timeout`` s; if it is
    still running, SIGTERM and wait ``grace`` s more (skipped when ``grace`` is 0), then ``before_kill(proc)``
    and SIGKILL.

    Returns True if the process exited by itself (before the signal, or within ``timeout`` of it), False if it
    needed SIGTERM or SIGKILL. ``proc.returncode`` is set on return either way."""
    if proc.poll() is not None:
        return True
    if sig is not None:
        proc.send_signal(sig)
    try:
        proc.wait(timeout)
        return True
    except subprocess.TimeoutExpired:
        pass
    LOG.warning("%s did not exit within %.0f s of signal %s", _describe(proc), timeout, sig or signal.SIGINT)
    if grace > 0:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace)
            return False
        except subprocess.TimeoutExpired:
            pass
    if before_kill is not None:
        before_kill(proc)
    proc.kill()
    proc.wait()
    return False


def _describe(proc: subprocess.Popen) -> str:
    args = proc.args if isinstance(proc.args, list) else [str(proc.args)]
    shown = args[3:5] if args[1:3] == ["-m", PEER_MODULE] else args[:2]
    return f"process {proc.pid} ({' '.join(map(str, shown))})"


class Peer:
    """One ``gazegrasp`` sub-command as a subprocess: stdout collected line by line (JSON summaries, ready
    lines), stderr to ``log_dir/NAME.log`` (or collected like stdout when ``log_dir`` is None).

    ``env`` adds variables to :func:`peer_env`. :meth:`stop` asks it to exit (SIGINT) and escalates; the exit
    code is :attr:`returncode`. ``killed`` marks a peer killed on purpose (:meth:`kill`)."""

    def __init__(self, name: str, argv: list[str], log_dir: Path | None = None, env: dict[str, str] | None = None,
                 *, base_env: dict[str, str] | None = None) -> None:
        self.name = name
        self.argv = list(argv)
        self.log = Path(log_dir) / f"{name}.log" if log_dir is not None else None
        self._lines: dict[str, list[str]] = {"stdout": [], "stderr": []}
        self._cond = threading.Condition()
        err_file = open(self.log, "w") if self.log is not None else subprocess.PIPE  # noqa: SIM115 (the child's)
        try:
            self.proc = spawn(self.argv, env=peer_env(env, base_env), stdout=subprocess.PIPE, stderr=err_file)
        finally:
            if self.log is not None:
                err_file.close()  # the child holds its own descriptor
        LOG.debug("started %s (pid %d): gazegrasp %s%s", name, self.proc.pid, " ".join(self.argv),
                  f" (stderr in {self.log})" if self.log else "")
        self.killed = False
        self.signaled = False
        self._readers = [self._reader("stdout", self.proc.stdout)]
        if self.log is None:
            self._readers.append(self._reader("stderr", self.proc.stderr))

    def _reader(self, stream: str, pipe) -> threading.Thread:
        def read() -> None:
            for line in pipe:
                with self._cond:
                    self._lines[stream].append(line.rstrip("\n"))
                    self._cond.notify_all()
            with self._cond:
                self._cond.notify_all()
        thread = threading.Thread(target=read, name=f"peer-{self.name}-{stream}", daemon=True)
        thread.start()
        return thread

    # ---- state
    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    @property
    def stdout(self) -> str:
        """Everything the peer wrote on stdout so far."""
        with self._cond:
            return "\n".join(self._lines["stdout"])

    def lines(self, stream: str = "stdout") -> list[str]:
        """The lines written so far on ``stream`` (``stderr`` only when there is no log file)."""
        with self._cond:
            return list(self._lines[stream])

    def wait_line(self, predicate: Callable[[str], bool] = bool, timeout: float = 10.0,
                  stream: str = "stdout") -> str:
        """The first line on ``stream`` for which ``predicate`` holds, waiting up to ``timeout`` s for it;
        ``RuntimeError`` (with the log's tail) if the peer exits without writing it, ``TimeoutError`` after
        ``timeout``."""
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cond:
            while True:
                lines = self._lines[stream]
                for line in lines[seen:]:
                    if predicate(line):
                        return line
                seen = len(lines)
                remaining = deadline - time.monotonic()
                if self.proc.poll() is not None and not any(t.is_alive() for t in self._readers):
                    raise RuntimeError(f"{self.name} exited with {self.proc.returncode} before the expected "
                                       f"line:\n{self.tail()}")
                if remaining <= 0:
                    raise TimeoutError(f"{self.name} wrote no expected line on {stream} in {timeout} s")
                self._cond.wait(min(remaining, 0.2))

    def json(self) -> dict:
        """The last stdout line that parses as a JSON object (a peer's ``--json`` summary), else ``{}``."""
        return last_json(self.lines())

    def tail(self, n: int = 15) -> str:
        """The last ``n`` lines of its stderr (log file or collected)."""
        if self.log is None:
            return "\n".join(self.lines("stderr")[-n:])
        try:
            return "\n".join(self.log.read_text().splitlines()[-n:])
        except OSError:
            return ""

    # ---- control
    def kill(self) -> None:
        """SIGKILL, on purpose (``killed`` is set: a killed peer's exit code is not a failure)."""
        self.killed = True
        self.proc.kill()

    def interrupt(self) -> None:
        """SIGINT once, without waiting (stop several peers in parallel, then :meth:`stop` each)."""
        if self.proc.poll() is None and not self.signaled:
            self.signaled = True
            self.proc.send_signal(signal.SIGINT)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT once (never a second one: it would hit the peer's cleanup; none if :meth:`interrupt` sent it),
        wait ``timeout`` s, then SIGTERM and 5 s, then kill (a peer in :data:`STACK_DUMP_COMMANDS` first dumps
        its threads' stacks into its log). Returns the exit code; the output readers are joined."""
        if self.proc.poll() is None:
            sig = None if self.signaled else signal.SIGINT
            self.signaled = True
            stop_process(self.proc, sig, timeout, grace=5.0, before_kill=self._dump_stacks)
        for thread in self._readers:
            thread.join(2.0)
        return int(self.proc.returncode)

    def _dump_stacks(self, proc: subprocess.Popen) -> None:
        if self.argv and self.argv[0] in STACK_DUMP_COMMANDS:
            proc.send_signal(signal.SIGUSR1)
            time.sleep(1.0)

    def __repr__(self) -> str:
        return f"Peer({self.name!r}, pid={self.proc.pid}, returncode={self.proc.poll()})"


# ---------------------------------------------------------------------------------------------------- presence
def wait_for(predicate: Callable[[], Any], timeout: float = 10.0, interval: float = 0.02,
             what: str = "condition") -> Any:
    """Poll ``predicate`` every ``interval`` s until it returns something truthy (returned);
    ``TimeoutError`` naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f"timed out after {timeout} s waiting for {what}")


def present(session: zenoh.Session, keys=None, timeout: float = 1.0) -> set[str]:
    """The devices whose liveliness token (``P/U/<device>/alive``) is declared now, as seen by ``session``."""
    if keys is None:
        # imported here, not at the top: keeps start-up fast
        from edge.keys import Keys

        keys = Keys()
    replies = session.liveliness().get(keys.alive_all, timeout=timeout)
    return {str(r.ok.key_expr).split("/")[-2] for r in replies if r.ok is not None}


def wait_present(session: zenoh.Session, names: str | Iterable[str], timeout: float = 30.0, keys=None,
                 peers: Iterable[Peer] = (), interval: float = 0.2) -> set[str]:
    """Wait until every device in ``names`` is present (returns the present set). Fails early with
    ``RuntimeError`` and the log's tail if one of ``peers`` exits meanwhile; ``TimeoutError`` naming the
    missing devices after ``timeout`` s."""
    wanted = {names} if isinstance(names, str) else set(names)
    peers = list(peers)
    deadline = time.monotonic() + timeout
    seen: set[str] = set()
    while True:
        seen = present(session, keys)
        if wanted <= seen:
            return seen
        for p in peers:
            if p.proc.poll() is not None:
                raise RuntimeError(f"{p.name} exited with {p.proc.returncode}:\n{p.tail()}")
        if time.monotonic() >= deadline:
            raise TimeoutError(f"peers {sorted(wanted - seen)} did not come up in {timeout:.0f} s")
        time.sleep(interval)


class Observer:
    """The supervisor's own Zenoh session on the loopback router at ``port``: who is present (liveliness
    tokens) and each device's latest health message (``health``, by device; undecodable ones are counted in
    ``rejected``). Subclasses add their own subscribers to ``subs`` (closed by :meth:`close`) and guard their
    state with ``lock``."""

    def __init__(self, port: int, keys=None) -> None:
        # imported here, not at the top: keeps start-up fast
        from edge import wire
        from edge.keys import Keys
        from peers.runtime.session import open_loopback_session
        from peers.runtime.stats import StreamStats

        self.wire, self.keys = wire, keys or Keys()
        self.session = open_loopback_session(port)
        self.lock = threading.Lock()
        self.stats = StreamStats()  # what this observer received, rejected (by reason) and failed on
        self.health: dict[str, Any] = {}
        self.subs: list[Any] = [self._sub(self.keys.health_all, "health", wire.decode_health, self._on_health)]

    def _sub(self, key: str, stream: str, decoder, handler):
        """Subscribe ``handler(received)`` to ``key`` through the peers' one subscriber helper."""
        # imported here, not at the top: keeps start-up fast
        from peers.runtime.receiving import subscribe_decoded

        return subscribe_decoded(self.session, key, self.stats, handler, stream=stream, decoder=decoder)

    def _on_health(self, rx) -> None:
        with self.lock:
            self.health[rx.msg.device] = rx.msg

    @property
    def rejected(self) -> int:
        """Messages this observer refused as malformed."""
        return self.stats.totals()["rejected"]

    def alive(self) -> set[str]:
        """The devices present now."""
        return present(self.session, self.keys)

    def wait_alive(self, names: str | Iterable[str], peers: Iterable[Peer] = (), timeout: float = 120.0) -> None:
        """:func:`wait_present` on this session (``RuntimeError`` on a timeout too, as the demo reports it)."""
        try:
            wait_present(self.session, names, timeout, self.keys, peers)
        except TimeoutError as e:
            raise RuntimeError(str(e)) from None

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()

    def __enter__(self) -> Observer:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()
