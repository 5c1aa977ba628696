"""Routing behind a router on the flight model's one link (mavlink_bridge.routing)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as ml

from mavlink_bridge.routing import SharedLinkRouter

GCS, COMPANION, US = (255, 230), (1, 191), (1, 1)


def wire(msg, src):
    mav = ml.MAVLink(None, *src)
    return mav.decode(bytearray(msg.pack(mav)))


def router_with(*heard):
    r = SharedLinkRouter(*US)
    for src, kind in heard:
        r.heard(*src, kind)
    return r


def test_with_the_companion_alone_on_the_link_nothing_is_forwarded():
    r = router_with((COMPANION, ml.MAV_TYPE_ONBOARD_CONTROLLER))
    assert not r.route(wire(ml.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3), COMPANION))
    assert not r.route(wire(ml.MAVLink_param_value_message(b"K", 1.0, 9, 1, 0), COMPANION))


def test_messages_for_the_companion_from_the_gcs_and_its_replies_go_back_on_the_link():
    r = router_with((GCS, ml.MAV_TYPE_GCS), (COMPANION, ml.MAV_TYPE_ONBOARD_CONTROLLER))
    assert r.route(wire(ml.MAVLink_param_set_message(1, 191, b"AISMC_K_R", 2.0, 9), GCS))
    assert r.route(wire(ml.MAVLink_param_request_list_message(1, 0), GCS))  # every component of system 1
    assert r.route(wire(ml.MAVLink_param_value_message(b"AISMC_K_R", 2.0, 9, 31, 9), COMPANION))  # broadcast
    assert r.route(wire(ml.MAVLink_command_ack_message(511, 0, 0, 0, 255, 230), COMPANION))  # to the GCS
    assert r.forwarded == 4


def test_what_is_ours_the_loop_and_a_gcs_broadcast_are_not_forwarded():
    r = router_with((GCS, ml.MAV_TYPE_GCS), (COMPANION, ml.MAV_TYPE_ONBOARD_CONTROLLER))
    assert not r.route(wire(ml.MAVLink_param_request_list_message(1, 1), GCS))  # for us alone
    cmd = ml.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.5] * 8)
    assert not r.route(wire(cmd, COMPANION))
    assert not r.route(wire(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), GCS))
    assert not r.route(wire(ml.MAVLink_param_set_message(1, 77, b"X", 1.0, 9), GCS))  # nobody 1:77 here
    assert r.forwarded == 0


def test_sources_never_heard_by_heartbeat_and_foreign_samples_are_not_reflected():
    r = router_with((GCS, ml.MAV_TYPE_GCS), (COMPANION, ml.MAV_TYPE_ONBOARD_CONTROLLER))
    forged = (77, 191)  # a flood's made-up id: no HEARTBEAT
    assert not r.route(wire(ml.MAVLink_param_value_message(b"X", 1.0, 9, 1, 0), forged))
    assert not r.route(wire(ml.MAVLink_param_set_message(1, 191, b"AISMC_K_R", 9.0, 9), forged))
    assert not r.route(wire(ml.MAVLink_attitude_message(5, 0.5, 0, 0, 0, 0, 0), GCS))  # only ours reach the companion
    assert r.forwarded == 0
