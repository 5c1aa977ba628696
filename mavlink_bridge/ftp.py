"""MAVLink FTP, answered as a component with no file system: every request gets its NAK at once.

Why: MAVProxy (``param_ftp``, on by default) and QGroundControl first try to download parameters or
component metadata over MAVLink FTP (https://mavlink.io/en/services/ftp.html) and fall back to the
parameter protocol only when that fails. Unanswered, each try costs a client its FTP timeout; a NAK makes
it fall back at once.

Reply rules: TerminateSession and ResetSessions are ACKed (there is nothing to end); OpenFileRO,
ListDirectory and every other file operation get NAK ``MAV_FTP_ERR_FILENOTFOUND``; an opcode we do not
know gets NAK ``MAV_FTP_ERR_UNKNOWNCOMMAND``. The reply's ``seq`` is the request's + 1 and its
``req_opcode`` the request's opcode, as the protocol asks. Pure: a decoded message in, a message out.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import common as _ml

__all__ = ["ftp_reply", "MESSAGE_ID"]

MESSAGE_ID = _ml.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL
_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset
_PAYLOAD_LEN = 251
_ACKED = {_ml.MAV_FTP_OPCODE_TERMINATESESSION, _ml.MAV_FTP_OPCODE_RESETSESSION}
_FILE_OPS = {getattr(_ml, n) for n in dir(_ml) if n.startswith("MAV_FTP_OPCODE_")} - {
    _ml.MAV_FTP_OPCODE_ACK, _ml.MAV_FTP_OPCODE_NAK, _ml.MAV_FTP_OPCODE_NONE, _ml.MAV_FTP_OPCODE_ENUM_END}


def ftp_reply(msg: Any, system_id: int, component_id: int) -> Any | None:
    """The reply to a FILE_TRANSFER_PROTOCOL addressed to us; None for anything else."""
    if msg.get_msgId() != MESSAGE_ID:
        return None
    comp = msg.target_component
    if (msg.target_system != system_id and msg.target_system != 0) or (comp != component_id and comp != 0):
        return None
    payload = bytes(msg.payload)
    if len(payload) < _HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, offset = _HEADER.unpack_from(payload)
    if opcode in _ACKED:
        reply, data = _ml.MAV_FTP_OPCODE_ACK, b""
    elif opcode in _FILE_OPS:
        reply, data = _ml.MAV_FTP_OPCODE_NAK, bytes([_ml.MAV_FTP_ERR_FILENOTFOUND])
    else:
        reply, data = _ml.MAV_FTP_OPCODE_NAK, bytes([_ml.MAV_FTP_ERR_UNKNOWNCOMMAND])
    body = _HEADER.pack((seq + 1) % 65536, session, reply, len(data), opcode, 0, 0, offset) + data
    body += bytes(_PAYLOAD_LEN - len(body))
    return _ml.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(), list(body))
