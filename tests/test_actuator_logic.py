import math

import pytest

from edge.actuator_logic import ActuatorLogic, ActuatorParams
from edge.taxonomy import GRASPS

P = ActuatorParams(deadman_s=0.5, min_dwell_s=0.3, max_age_s=0.25)


def cmd(logic, now, t, g, seq=-1, t_local=None, name=None):
    return logic.on_command(now, t, g, GRASPS[g] if name is None else name, seq, t_local)


def test_starts_safe_and_follows_commands():
    lg = ActuatorLogic(P)
    start = lg.start(0.0)
    assert start.grasp == 0 and start.reason == "start"
    ch = cmd(lg, 1.0, 100.0, 3, seq=1)
    assert ch.grasp == 3 and ch.name == GRASPS[3] and ch.reason == "command" and ch.command_seq == 1
    assert cmd(lg, 1.01, 100.01, 3) is None  # same grasp: no change
    assert lg.counters["accepted"] == 2


def test_dwell_holds_then_applies_latest_pending():
    lg = ActuatorLogic(P)
    lg.start(0.0)
    assert cmd(lg, 1.0, 10.0, 3).grasp == 3
    assert cmd(lg, 1.1, 10.1, 5) is None and lg.pending == (5, -1)
    assert cmd(lg, 1.2, 10.2, 6) is None  # newest pending wins
    assert lg.tick(1.29) is None
    ch = lg.tick(1.30)
    assert ch.grasp == 6 and ch.reason == "command"
    assert lg.counters["held_by_dwell"] == 2


def test_pending_cancelled_when_command_returns_to_current():
    lg = ActuatorLogic(P)
    lg.start(0.0)
    cmd(lg, 1.0, 10.0, 3)
    cmd(lg, 1.1, 10.1, 5)
    cmd(lg, 1.2, 10.2, 3)
    assert lg.pending is None and lg.tick(1.5) is None and lg.grasp == 3


def test_deadman_goes_safe_immediately_ignoring_dwell_and_only_once():
    lg = ActuatorLogic(P)
    lg.start(0.0)
    cmd(lg, 1.0, 10.0, 4)
    assert lg.tick(1.5) is None  # exactly the timeout: still fine
    ch = lg.tick(1.51)
    assert ch.grasp == 0 and ch.reason == "deadman"
    assert lg.tick(1.6) is None and lg.counters["deadman_trips"] == 1
    # a fresh command afterwards is followed again (after the dwell since the dead-man change)
    assert cmd(lg, 1.7, 10.7, 4) is None
    assert lg.tick(1.81).grasp == 4


def test_deadman_while_pending_drops_pending():
    lg = ActuatorLogic(P)
    lg.start(0.0)
    cmd(lg, 1.0, 10.0, 4)
    cmd(lg, 1.1, 10.1, 7)
    assert lg.tick(1.7).reason == "deadman" and lg.pending is None and lg.grasp == 0


def test_out_of_order_stale_and_malformed_rejected():
    lg = ActuatorLogic(P)
    lg.start(0.0)
    cmd(lg, 1.0, 10.0, 2)
    assert cmd(lg, 1.5, 9.0, 5) is None and lg.counters["out_of_order"] == 1
    assert cmd(lg, 1.5, 10.0, 5) is None and lg.counters["out_of_order"] == 2  # duplicate (t, seq)
    assert cmd(lg, 1.5, 10.5, 5, t_local=1.2) is None and lg.counters["stale"] == 1
    assert cmd(lg, 1.5, 10.6, 99, name="x") is None
    assert cmd(lg, 1.5, 10.6, 5, name="power_sphere_typo") is None
    assert cmd(lg, 1.5, math.nan, 5) is None
    assert lg.counters["malformed"] == 3 and lg.grasp == 2
    # the stale/malformed commands did not refresh the dead man
    assert lg.tick(1.51).reason == "deadman"


def test_same_time_ordered_by_seq():
    lg = ActuatorLogic(ActuatorParams(min_dwell_s=0.0))
    lg.start(0.0)
    assert cmd(lg, 1.0, 10.0, 2, seq=7).grasp == 2
    assert cmd(lg, 1.0, 10.0, 3, seq=8).grasp == 3  # emitted in the same poll, newer
    assert cmd(lg, 1.0, 10.0, 4, seq=8) is None and cmd(lg, 1.0, 10.0, 4, seq=6) is None
    assert lg.counters["out_of_order"] == 2


def test_restarted_fusion_with_new_seq_is_followed_if_time_moves_on():
    lg = ActuatorLogic(P)
    lg.start(0.0)
    cmd(lg, 1.0, 10.0, 2, seq=500)
    assert cmd(lg, 1.4, 10.4, 3, seq=0).grasp == 3


def test_shutdown_goes_safe():
    lg = ActuatorLogic(P)
    lg.start(0.0)
    cmd(lg, 1.0, 10.0, 2)
    assert lg.shutdown(1.1).reason == "shutdown" and lg.grasp == 0
    assert lg.shutdown(1.2) is None


def test_params_validated():
    with pytest.raises(ValueError):
        ActuatorParams(deadman_s=0)
    with pytest.raises(ValueError):
        ActuatorParams(safe_grasp=42)


def test_future_commands_rejected_with_and_without_clock_map():
    lg = ActuatorLogic(P)
    lg.start(0.0)
    assert cmd(lg, 1.0, 100.0, 1, seq=1, t_local=0.99).grasp == 1
    assert cmd(lg, 1.4, 3700.0, 7, seq=2, t_local=3600.4) is None  # an hour ahead of the clock map
    assert cmd(lg, 1.5, 3700.0, 7, seq=3) is None  # no map: jumps ahead of the command flow
    assert lg.counters["future"] == 2 and lg.grasp == 1
    assert cmd(lg, 1.71, 100.71, 2, seq=4, t_local=1.70).grasp == 2  # real commands are not locked out
    assert cmd(lg, 1.9, 100.95, 3, seq=5) is None and lg.counters["future"] == 2  # normal advance + jitter ok


def test_ordering_reanchored_after_deadman():
    """A fusion peer restarted on another (earlier) clock is followed again once the dead man tripped."""
    lg = ActuatorLogic(P)
    lg.start(0.0)
    cmd(lg, 1.0, 500.0, 2)
    assert cmd(lg, 1.2, 10.0, 3) is None and lg.counters["out_of_order"] == 1
    assert lg.tick(1.6).reason == "deadman"
    assert cmd(lg, 1.7, 10.5, 3) is None  # accepted (new anchor), held by the dwell since the dead-man change
    assert lg.counters["accepted"] == 2 and lg.tick(1.91).grasp == 3


def _state(lg):
    return (lg.grasp, lg.pending, lg.last_cmd_t, lg.last_cmd_seq, lg.changed_at, dict(lg.counters))


def test_next_due_names_when_tick_has_work():
    lg = ActuatorLogic(P)
    lg.start(0.0)
    assert lg.next_due() == math.inf  # safe posture, nothing commanded: nothing to do until a command
    cmd(lg, 1.0, 10.0, 3)
    assert lg.next_due() == 1.5  # the dead man
    cmd(lg, 1.1, 10.1, 5)  # held by the dwell
    assert lg.next_due() == pytest.approx(1.3)
    before = _state(lg)
    assert lg.tick(1.29) is None and _state(lg) == before
    assert lg.tick(1.3).grasp == 5 and lg.next_due() == pytest.approx(1.6)
    assert lg.tick(1.61).reason == "deadman" and lg.next_due() == math.inf


def test_ticking_at_next_due_gives_the_changes_of_polling_every_millisecond():
    """The peer sleeps until next_due instead of polling: both schedules must make the same changes."""
    import random

    rng = random.Random(7)
    for _ in range(40):
        commands, t = [], 0.0
        for seq in range(rng.randint(1, 30)):
            t += rng.choice([0.01, 0.05, 0.2, 0.45, 0.6, 1.2])
            commands.append((round(t, 3), rng.randrange(len(GRASPS)), seq))
        end = t + 2.0
        polled, driven = ActuatorLogic(P), ActuatorLogic(P)
        polled.start(0.0)
        driven.start(0.0)
        got_polled, got_driven = [], []
        k = 0
        for step in range(int(end * 1000) + 1):  # polling: a tick every 1 ms, commands at their times
            now = step / 1000
            while k < len(commands) and commands[k][0] <= now:
                c = cmd(polled, commands[k][0], commands[k][0], commands[k][1], commands[k][2])
                got_polled += [c] if c else []
                k += 1
            c = polled.tick(now)
            got_polled += [c] if c else []
        now, k = 0.0, 0
        while now <= end:  # due-driven: a tick only when next_due says (plus the peer's slack), or a command
            due = driven.next_due() + 0.001
            if k < len(commands) and commands[k][0] <= due:
                now = commands[k][0]
                c = cmd(driven, now, now, commands[k][1], commands[k][2])
                k += 1
            else:
                now = due if due < math.inf else end + 1
                c = driven.tick(now) if now <= end else None
            got_driven += [c] if c else []
        assert [(c.grasp, c.reason, c.command_seq) for c in got_driven] == \
            [(c.grasp, c.reason, c.command_seq) for c in got_polled]
        # each change within the slack of the polled one (a chain of dwells adds one slack per change)
        assert all(abs(a.t - b.t) <= 0.0011 * (i + 1)
                   for i, (a, b) in enumerate(zip(got_driven, got_polled, strict=True)))
        assert driven.counters == polled.counters
