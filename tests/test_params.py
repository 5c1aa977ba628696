"""The parameter protocol of one component (mavlink_bridge.params), on decoded messages."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as ml

from mavlink_bridge.params import Param, ParamTable


def wire(msg, src=(255, 190)):
    """``msg`` as a receiver decodes it (packed by a sender with ids ``src``)."""
    mav = ml.MAVLink(None, *src)
    return mav.decode(bytearray(msg.pack(mav)))


def table():
    state = {"gain": 1.0}

    def set_gain(v):
        if v < 0:
            raise ValueError("gain: expected >= 0")
        state["gain"] = v
        return v

    t = ParamTable([Param("GAIN_ROLL_16CHAR", 1.0, set_gain), Param("RATE_HZ", 100.0, None)], 1, 191)
    return t, state


def test_request_list_answers_every_parameter_in_index_order_with_its_count():
    t, _ = table()
    replies = t.handle(wire(ml.MAVLink_param_request_list_message(1, 191)))
    decoded = [wire(r, (1, 191)) for r in replies]
    assert [(m.param_id, m.param_value, m.param_count, m.param_index, m.param_type) for m in decoded] == [
        ("GAIN_ROLL_16CHAR", 1.0, 2, 0, ml.MAV_PARAM_TYPE_REAL32), ("RATE_HZ", 100.0, 2, 1, ml.MAV_PARAM_TYPE_REAL32)]


@pytest.mark.parametrize("target", [(1, 0), (0, 0), (1, 191)])
def test_requests_to_every_component_or_system_are_ours(target):
    t, _ = table()
    assert len(t.handle(wire(ml.MAVLink_param_request_list_message(*target)))) == 2


@pytest.mark.parametrize("target", [(1, 1), (2, 191)])
def test_requests_for_another_component_are_not_answered(target):
    t, _ = table()
    assert t.handle(wire(ml.MAVLink_param_request_list_message(*target))) == []


def test_request_read_by_index_and_by_name_and_unknown_gets_nothing():
    t, _ = table()
    by_index = t.handle(wire(ml.MAVLink_param_request_read_message(1, 191, b"", 1)))
    by_name = t.handle(wire(ml.MAVLink_param_request_read_message(1, 191, b"GAIN_ROLL_16CHAR", -1)))
    assert wire(by_index[0]).param_id == "RATE_HZ" and wire(by_name[0]).param_index == 0
    assert t.handle(wire(ml.MAVLink_param_request_read_message(1, 191, b"NOPE", -1))) == []
    assert t.handle(wire(ml.MAVLink_param_request_read_message(1, 191, b"", 7))) == []


def test_set_waits_for_the_commit_then_applies_and_answers_with_the_value_in_effect():
    t, state = table()
    assert t.handle(wire(ml.MAVLink_param_set_message(1, 191, b"GAIN_ROLL_16CHAR", 2.5, 9))) == []
    assert state["gain"] == 1.0 and t.pending  # nothing changes between sample boundaries
    replies, changes = t.commit()
    assert state["gain"] == 2.5 and not t.pending
    assert wire(replies[0]).param_value == 2.5
    assert changes[0].as_dict() == {"param": "GAIN_ROLL_16CHAR", "requested": 2.5, "old": 1.0, "new": 2.5,
                                    "by": "255:190", "accepted": True, "error": None}


@pytest.mark.parametrize("name, value, error", [("GAIN_ROLL_16CHAR", -1.0, "gain: expected >= 0"),
                                                 ("GAIN_ROLL_16CHAR", math.nan, "not a finite number"),
                                                 ("RATE_HZ", 50.0, "read-only")])
def test_a_refused_set_answers_the_old_value_and_says_why(name, value, error):
    t, state = table()
    t.handle(wire(ml.MAVLink_param_set_message(1, 191, name.encode(), value, 9)))
    replies, changes = t.commit()
    assert wire(replies[0]).param_value == t.value(name) and state["gain"] == 1.0
    assert not changes[0].as_dict()["accepted"] and error in changes[0].error


def test_unknown_set_is_not_answered_and_names_longer_than_16_are_refused():
    t, _ = table()
    t.handle(wire(ml.MAVLink_param_set_message(1, 191, b"NOPE", 1.0, 9)))
    assert t.commit() == ([], [])
    with pytest.raises(ValueError, match="1..16 ASCII"):
        Param("X" * 17, 0.0)
