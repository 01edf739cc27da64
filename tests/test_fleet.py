"""peers.runtime.fleet.LoopbackFleet: the router first, peers waited for by presence, all stopped on exit."""

from __future__ import annotations

import pytest

from peers.runtime.fleet import LoopbackFleet, SystemObserver


def test_fleet_starts_in_order_waits_by_presence_and_stops_everything(tmp_path):
    with LoopbackFleet(tmp_path) as fleet:
        assert isinstance(fleet.observer, SystemObserver)
        assert fleet.peers["router"].returncode is None  # it accepts connections: the observer's session is open
        fleet.start("actuator", ["actuator", *fleet.flags, "--json"])
        fleet.wait_present({"actuator"})
        assert "actuator" in fleet.observer.alive()
    assert list(fleet.codes) == ["actuator", "router"]  # the router stops last
    assert fleet.codes == {"actuator": 0, "router": 0}
    assert all(p.returncode is not None for p in fleet.peers.values())
    assert (tmp_path / "actuator.log").exists()


def test_a_peer_that_exits_fails_the_wait_early_with_its_log(tmp_path):
    with LoopbackFleet(tmp_path) as fleet:
        fleet.start("fusion", ["fusion", *fleet.flags, "--model", str(tmp_path / "missing.npz")])
        with pytest.raises(RuntimeError, match="fusion exited with 2"):
            fleet.wait_present({"fusion"}, timeout=120.0)
    assert fleet.codes["fusion"] == 2 and fleet.codes["router"] == 0
