"""MAVLink 2 message signing: the shared secret, and pymavlink's signing with two faults of it corrected.

Signing (https://mavlink.io/en/guide/message_signing.html) appends to every frame a link id, a 48-bit
timestamp (10 us units since 2015-01-01 GMT) and the first 6 bytes of SHA-256(secret key + frame +
link id + timestamp). A receiver with the key refuses unsigned frames (MAVLink 1 frames cannot be signed),
frames whose signature does not match, and replays: per stream (link id, system id, component id) a
timestamp must be newer than the last one accepted, and a stream it has not seen must not be more than
one minute older than its own clock.

pymavlink does the framing and parsing (``MAVLink.signing``); :func:`enable` sets it up and changes two
things, both on the one ``MAVLink`` object, nothing global:

* **The replay window moves only on a good signature.** pymavlink's ``check_signature`` records a frame's
  timestamp for its stream *before* it compares the signature, so one forged frame with a far-future
  timestamp and a spoofed source (no key needed) makes every later genuine frame of that stream "old":
  the real companion would be locked out. :class:`Guard` checks the signature first.
* **The send timestamp follows the wall clock.** pymavlink starts it at the wall clock and adds 1 per
  frame, so a process that sends 200 frames/s falls behind real time by ~1 s every second; a peer started
  a minute later would then refuse its stream as stale. Here it is ``max(last + 1, now)``, as the
  specification asks.

Where the key comes from: a key file (``--signing-key-file``) or ``$AISMC_SITL_SIGNING_KEY``, never a
command-line value, never written to a log or summary. Either holds 64 hex digits (the 32-byte key itself)
or any other text, a passphrase, whose SHA-256 is the key (what MAVProxy's ``signing setup`` does).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import sys
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any

__all__ = ["KEY_ENV", "SigningError", "load_key", "add_key_argument", "generate_key", "key_hex", "enable", "Guard", "now_10us",
           "REFUSAL_REASONS"]

KEY_ENV = "AISMC_SITL_SIGNING_KEY"
EPOCH_2015_S = 1420070400  # 2015-01-01T00:00:00Z
NEW_STREAM_WINDOW = 6000 * 1000  # 60 s in 10 us units: how far behind our clock a new stream may start
REFUSAL_REASONS = ("unsigned", "bad_signature", "replay")


class SigningError(ValueError):
    """The signing key cannot be read; the message names where from and why (never the key)."""


def now_10us() -> int:
    """The signing clock: 10 us units since 2015-01-01 GMT."""
    return int((time.time() - EPOCH_2015_S) * 100_000)


def _key_from_text(text: str, where: str) -> bytes:
    text = text.strip()
    if not text:
        raise SigningError(f"{where}: empty (expected 64 hex digits or a passphrase)")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def load_key(path: str | os.PathLike[str] | None = None, env: Any = None) -> bytes | None:
    """The 32-byte key from ``path`` if given, else from ``$AISMC_SITL_SIGNING_KEY``; None if neither.

    A key file others can read draws a warning on stderr (it is a secret)."""
    environ = os.environ if env is None else env
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
            mode = p.stat().st_mode
        except (OSError, UnicodeDecodeError) as exc:
            raise SigningError(f"signing key file {p}: cannot read it ({getattr(exc, 'strerror', None) or exc})") from None
        if mode & (stat.S_IRGRP | stat.S_IROTH):
            print(f"warning: signing key file {p} is readable by other users (chmod 600 it)", file=sys.stderr, flush=True)
        return _key_from_text(text, f"signing key file {p}")
    value = environ.get(KEY_ENV)
    if value is None:
        return None
    return _key_from_text(value, f"${KEY_ENV}")


def add_key_argument(parser: Any, does: str) -> None:
    """``--signing-key-file FILE`` on an argparse ``parser``; ``does``: what signing does in that process."""
    parser.add_argument("--signing-key-file", metavar="FILE",
                        help=f"MAVLink 2 signing: {does}; the file holds 64 hex digits or a passphrase "
                             f"(or set ${KEY_ENV})")


def generate_key() -> bytes:
    """A fresh random 32-byte key (the launcher's per-run key)."""
    return secrets.token_bytes(32)


def key_hex(key: bytes) -> str:
    """``key`` as the 64 hex digits ``load_key`` reads back."""
    return key.hex()


class Guard:
    """Checks the signature of each signed frame pymavlink parses (it replaces ``MAVLink.check_signature``)
    and is pymavlink's ``allow_unsigned_callback`` (which says no), so that every frame pymavlink refuses
    leaves its reason, in order, in ``pending``: pymavlink parses a whole datagram before the endpoint sees
    its messages, and :meth:`refusal` then takes the reasons in the same order."""

    def __init__(self, mav: Any, key: bytes):
        self.mav = mav
        self.key = key
        self.refused: Counter[str] = Counter()
        self.accepted = 0
        self.pending: deque[str] = deque()
        self._checked_bad = False  # check() just refused: pymavlink asks allow_unsigned next, for the same frame

    def check(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        signing = self.mav.signing
        tlow, thigh = self.mav.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], src_system, src_component)
        digest = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            return self._refuse("bad_signature")
        last = signing.stream_timestamps.get(stream)
        if (last is not None and timestamp <= last) or (last is None and timestamp + NEW_STREAM_WINDOW < signing.timestamp):
            return self._refuse("replay")
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        self.accepted += 1
        return True

    def _refuse(self, reason: str) -> bool:
        self.pending.append(reason)
        self._checked_bad = True
        return False

    def allow_unsigned(self, _mav: Any, _msg_id: int) -> bool:
        """pymavlink asks this for an unsigned frame, and again for one whose signature check failed."""
        if self._checked_bad:
            self._checked_bad = False  # the same frame: its reason is already pending
        else:
            self.pending.append("unsigned")
        return False

    def refusal(self) -> str:
        """Why the oldest frame pymavlink refused and the endpoint has not yet counted was refused."""
        reason = self.pending.popleft() if self.pending else "unsigned"
        self.refused[reason] += 1
        return reason

    def summary(self) -> dict[str, Any]:
        return {"enabled": True, "accepted": self.accepted,
                "refused": {r: self.refused.get(r, 0) for r in REFUSAL_REASONS},
                "refused_total": sum(self.refused.values())}


def enable(mav: Any, key: bytes, link_id: int = 0) -> Guard:
    """Sign everything ``mav`` (a pymavlink ``MAVLink``) sends and refuse what is not signed with ``key``."""
    if len(key) != 32:
        raise SigningError(f"signing key: expected 32 bytes, got {len(key)}")
    if not 0 <= link_id <= 255:
        raise SigningError(f"signing link id: expected 0..255, got {link_id}")
    dialect = sys.modules[type(mav).__module__]
    base = dialect.MAVLinkSigning

    class _WallClockSigning(base):  # type: ignore[misc, valid-type]
        """``timestamp`` reads as max(stored, wall clock): pymavlink's ``+= 1`` then gives max(last + 1, now)."""

        @property
        def timestamp(self) -> int:
            return max(self._timestamp, now_10us())

        @timestamp.setter
        def timestamp(self, value: int) -> None:
            self._timestamp = value

    signing = _WallClockSigning()
    signing.secret_key = key
    signing.sign_outgoing = True
    signing.link_id = link_id
    mav.signing = signing
    guard = Guard(mav, key)
    signing.allow_unsigned_callback = guard.allow_unsigned
    mav.check_signature = guard.check
    return guard
