"""MAVLink FTP answered at once as a component without files (mavlink_bridge.ftp)."""

from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import common as ml

from mavlink_bridge.ftp import ftp_reply

HEADER = struct.Struct("<HBBBBBBI")


def request(opcode, seq=41, target=(1, 1)):
    body = HEADER.pack(seq, 3, opcode, 0, 0, 0, 0, 0) + b"@PARAM/param.pck"
    body += bytes(251 - len(body))
    mav = ml.MAVLink(None, 255, 230)
    return mav.decode(bytearray(ml.MAVLink_file_transfer_protocol_message(0, *target, list(body)).pack(mav)))


@pytest.mark.parametrize("opcode, reply, error", [
    (ml.MAV_FTP_OPCODE_OPENFILERO, ml.MAV_FTP_OPCODE_NAK, ml.MAV_FTP_ERR_FILENOTFOUND),
    (ml.MAV_FTP_OPCODE_LISTDIRECTORY, ml.MAV_FTP_OPCODE_NAK, ml.MAV_FTP_ERR_FILENOTFOUND),
    (99, ml.MAV_FTP_OPCODE_NAK, ml.MAV_FTP_ERR_UNKNOWNCOMMAND),
    (ml.MAV_FTP_OPCODE_RESETSESSION, ml.MAV_FTP_OPCODE_ACK, None),
])
def test_every_request_gets_its_reply_at_once(opcode, reply, error):
    out = ftp_reply(request(opcode), 1, 1)
    seq, session, op, size, req_opcode, _, _, _ = HEADER.unpack_from(bytes(out.payload))
    assert (out.target_system, out.target_component) == (255, 230)
    assert (seq, session, op, req_opcode) == (42, 3, reply, opcode)
    assert (size, bytes(out.payload)[HEADER.size] if size else None) == ((1, error) if error is not None else (0, None))


def test_a_request_for_another_component_is_not_ours():
    assert ftp_reply(request(ml.MAV_FTP_OPCODE_OPENFILERO, target=(1, 191)), 1, 1) is None

