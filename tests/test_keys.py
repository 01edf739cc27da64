import pytest

from edge.keys import STREAMS, Keys


def test_default_layout():
    k = Keys()
    assert k.emg == "gazegrasp/default/armband/emg"
    assert k.gaze == "gazegrasp/default/glasses/gaze"
    assert k.frame == "gazegrasp/default/glasses/frame"
    assert k.frame_query == "gazegrasp/default/glasses/frame_query"
    assert k.grasp == "gazegrasp/default/fusion/grasp"
    assert k.fixation == "gazegrasp/default/fusion/fixation"
    assert k.posture == "gazegrasp/default/actuator/posture"
    assert k.clock("armband") == "gazegrasp/default/armband/clock"
    assert k.alive("recorder") == "gazegrasp/default/recorder/alive"
    assert k.health("fusion") == "gazegrasp/default/fusion/health"
    assert k.all == "gazegrasp/default/**"
    assert k.alive_all == "gazegrasp/default/*/alive"


def test_prefix_and_user_configurable_and_parse():
    k = Keys("lab/rig2", "alice")
    assert k.emg == "lab/rig2/alice/armband/emg"
    assert k.parse("lab/rig2/alice/glasses/gaze") == ("glasses", "gaze")
    for bad in ("lab/rig2/bob/glasses/gaze", "lab/rig2/alice/glasses", "lab/rig2/alice/a/b/c", "x"):
        with pytest.raises(ValueError):
            k.parse(bad)


@pytest.mark.parametrize("user", ["", "a/b", "*", "**", "a$b", "a?b", "a#b", "a b"])
def test_bad_chunks_rejected(user):
    with pytest.raises(ValueError):
        Keys(user=user)
    with pytest.raises(ValueError):
        Keys().key("armband", user)


def test_table_covers_every_stream():
    rows = Keys().table()
    keys = {r[0] for r in rows}
    for stream, (device, _) in STREAMS.items():
        assert f"gazegrasp/default/{device}/{stream}" in keys
    assert len(rows) == len(STREAMS) + 4
