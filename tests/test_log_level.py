"""``--log-level`` with real processes: the router's INFO ready line is shown by default and silenced by WARNING
(the global option, or ``$GAZEGRASP_LOG_LEVEL`` inherited by a spawned peer; a command's own ``--log-level``
wins over the environment); DEBUG shows the console script's debug line; a bad level is a one-line usage
error."""

from __future__ import annotations

from peers.runtime.loopback import PEER_ENV
from peers.runtime.supervision import Peer, free_port

READY = "listening on tcp/127.0.0.1:"
DEBUG_LINE = "router: pid "


def _router(name: str, pre: list[str], post: list[str], env: dict[str, str] | None = None) -> Peer:
    port = free_port()
    return Peer(name, [*pre, "router", "-l", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--json", *post],
                env=env, base_env={k: v for k, v in PEER_ENV.items() if k != "GAZEGRASP_LOG_LEVEL"})


def test_log_level_silences_info_and_shows_debug():
    routers = {"default": _router("default", [], []),
               "warning": _router("warning", ["--log-level=WARNING"], []),
               "warning-env": _router("warning-env", [], [], env={"GAZEGRASP_LOG_LEVEL": "WARNING"}),
               # a command's own --log-level wins over the environment
               "debug": _router("debug", [], ["--log-level", "DEBUG"], env={"GAZEGRASP_LOG_LEVEL": "ERROR"})}
    try:
        for r in routers.values():
            r.wait_line(lambda line: line.startswith("{"), timeout=180.0)  # up: the --json line on stdout
    finally:
        codes = {name: r.stop(timeout=20.0) for name, r in routers.items()}
    assert all(code == 0 for code in codes.values()), {n: (c, routers[n].tail()) for n, c in codes.items()}
    err = {name: routers[name].lines("stderr") for name in routers}
    for name in ("default", "debug"):
        assert any(READY in line for line in err[name]), (name, err[name])
    for name in ("warning", "warning-env"):
        assert not any(READY in line for line in err[name]), (name, err[name])
    assert any(DEBUG_LINE in line and "log level DEBUG" in line for line in err["debug"]), err["debug"]
    assert not any(DEBUG_LINE in line for line in err["default"]), err["default"]


def test_bad_log_level_is_a_one_line_usage_error(capsys):
    from peers.cli import main

    for argv in (["--log-level", "LOUD", "router"], ["router", "--log-level", "LOUD"], ["--log-level"]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (argv, err)
        assert "log" in err and ("LOUD" in err or "needs a level" in err), err
