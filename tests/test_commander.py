"""Who commands the rotors (mavlink_bridge.commander)."""

from __future__ import annotations

from mavlink_bridge.commander import MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER, CommanderPolicy

GENERIC = 0


def test_a_ground_station_heard_first_is_never_the_commander():
    p = CommanderPolicy()
    assert not p.heard(255, 230, MAV_TYPE_GCS) and not p.present and not p.allows(255, 230)
    assert not p.heard(1, 240, GENERIC)  # a router's own heartbeat neither
    assert "heard 1:240 (MAV_TYPE 0), 255:230 (MAV_TYPE 6, a ground station)" in p.waiting_for()
    assert p.heard(1, 191, MAV_TYPE_ONBOARD_CONTROLLER) and p.present
    assert p.commanders == {(1, 191)} and p.source == "first onboard controller heartbeat"


def test_the_first_onboard_controller_stays_the_only_commander():
    p = CommanderPolicy()
    p.heard(1, 191, MAV_TYPE_ONBOARD_CONTROLLER)
    assert not p.heard(1, 192, MAV_TYPE_ONBOARD_CONTROLLER)
    assert p.allows(1, 191) and not p.allows(1, 192)


def test_an_allow_list_commands_whatever_type_it_says_and_is_present_when_heard():
    p = CommanderPolicy([(255, 190)])
    assert p.allows(255, 190) and not p.present
    assert not p.heard(1, 191, MAV_TYPE_ONBOARD_CONTROLLER) and not p.allows(1, 191)
    assert p.heard(255, 190, MAV_TYPE_GCS) and p.present and p.source == "allow-list"


def test_the_first_refusal_of_each_source_is_said_once_with_ids_and_reason():
    p = CommanderPolicy([(1, 191)])
    p.heard(255, 230, MAV_TYPE_GCS)
    line = p.refusal_line(255, 230, "not_allowed", "from 255/230")
    assert line.startswith("refusing rotor commands from 255:230, MAV_TYPE 6: not_allowed") and "1:191" in line
    assert p.refusal_line(255, 230, "too_old", "later") is None
    assert p.refusal_line(1, 191, "too_old", "x").startswith("refusing rotor commands from 1:191: too_old")


def test_a_flood_of_forged_sources_is_said_for_the_first_few_then_once_for_the_rest():
    from mavlink_bridge.commander import MAX_SOURCES_TOLD

    p = CommanderPolicy()
    lines = [p.refusal_line(s, 191, "not_allowed", "x") for s in range(1, 200)]
    said = [line for line in lines if line is not None]
    assert len(said) == MAX_SOURCES_TOLD + 1 and "more than 8 sources" in said[-1]
