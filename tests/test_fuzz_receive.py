"""Bad input on the receive paths, over real UDP sockets on loopback (no mocks).

a. In process: an :class:`~mavlink_bridge.endpoint.Endpoint` (``udpin``) fed by a raw socket with
   hypothesis-made datagrams. The oracle is an independent MAVLink framer written here from the
   serialization spec (https://mavlink.io/en/guide/serialization.html), using only the dialect's
   ``crc_extra`` table and CRC-16/MCRF4XX: it cuts a datagram into units exactly as a robust MAVLink
   parser must (a run of bytes that are not a magic byte is one bad prefix; at a magic byte the length
   byte says how many bytes the frame takes, +13 if the signed flag is set; an incomplete tail is
   truncated) and classifies each unit (valid, bad CRC, unknown id, bad incompat flags). The endpoint's
   counters must move by exactly that, per datagram, and it must hand out exactly the valid frames, byte
   for byte, in order.
b. The flight model process (``aismc-sitl sim``, lockstep) with a real companion process, while a
   fuzzer floods the sim's port with garbage and with SET_ACTUATOR_CONTROL_TARGET that must be refused
   (:data:`BAD_COMMANDS`). The sim must complete, count every refused command by reason and every garbage
   frame by reason, and its time series must equal, byte for byte, the same run without the fuzzer.
c. The companion process against a fake vehicle socket: garbage and ATTITUDE with NaN / inf / huge
   values from strangers (wrong source ids, another socket) while it runs, then the same values from the
   vehicle itself. It must never crash, must count what it received from strangers without acting on it
   (its commands stay bit-for-bit those of the oracle), and must never send a non-finite control.

Budget (2-core machine, idle / loaded by other jobs): a. ~5 / 8 s (about 2,700 datagrams), b. ~4 s (two
runs of sim + companion; 8,000 to 35,000 datagrams), c. ~5 s (1,200 datagrams and 7 short runs).
Hypothesis is derandomized with no database; the floods are made by seeded RNGs. Every test asserts how
many inputs it tried (``MIN_TRIED``) and prints it (``pytest -s``).
"""

from __future__ import annotations

import json
import math
import os
import random
import select
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as ml  # noqa: E402

from mavlink_bridge.endpoint import Endpoint  # noqa: E402
from sitl.runner import resolve_spec  # noqa: E402

from companion_peers import TIMEOUT_S, Oracle, Vehicle, sample  # noqa: E402

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"

MIN_TRIED = {"endpoint_datagrams": 1500, "endpoint_interleaved": 300, "sim_flood": 3000, "companion_flood": 1000}


def fuzz_settings(n: int) -> settings:
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck), print_blob=True)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --------------------------------------------------------------------------------------------------
# The oracle: an independent MAVLink framer

MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
SIGNATURE_LEN = 13
REASONS = ("bad_prefix", "truncated", "bad_crc", "unknown_id", "other")


def crc16(data: bytes) -> int:
    """CRC-16/MCRF4XX (X.25 polynomial, init 0xFFFF, no final xor), bit by bit from its definition."""
    crc = 0xFFFF
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def frame_units(data: bytes) -> list[tuple[str, bytes]]:
    """The units a robust MAVLink parser must cut ``data`` into: ``("valid", frame)`` or ``(reason, bytes)``."""
    out: list[tuple[str, bytes]] = []
    i, n = 0, len(data)
    while i < n:
        if data[i] not in (MAGIC_V1, MAGIC_V2):
            j = i + 1
            while j < n and data[j] not in (MAGIC_V1, MAGIC_V2):
                j += 1
            out.append(("bad_prefix", data[i:j]))
            i = j
            continue
        v2 = data[i] == MAGIC_V2
        if n - i < 3:
            out.append(("truncated", data[i:]))
            break
        signed = v2 and bool(data[i + 2] & 0x01)
        length = data[i + 1] + (10 if v2 else 6) + 2 + (SIGNATURE_LEN if signed else 0)
        if n - i < length:
            out.append(("truncated", data[i:]))
            break
        unit = data[i : i + length]
        i += length
        if v2 and unit[2] & ~0x01:
            out.append(("other", unit))  # incompatibility flags we do not understand: refuse the frame
            continue
        msg_id = (unit[7] | unit[8] << 8 | unit[9] << 16) if v2 else unit[5]
        cls = ml.mavlink_map.get(msg_id)
        if cls is None:
            out.append(("unknown_id", unit))
            continue
        end = len(unit) - (SIGNATURE_LEN if signed else 0)
        if crc16(unit[1 : end - 2] + bytes([cls.crc_extra])) != unit[end - 2] | unit[end - 1] << 8:
            out.append(("bad_crc", unit))
            continue
        out.append(("valid", unit))
    return out


def expected_counts(units: list[tuple[str, bytes]]) -> Counter:
    c: Counter = Counter()
    for kind, _ in units:
        if kind == "valid":
            c["received"] += 1
        else:
            c["bad_data"] += 1
            c[f"bad_data:{kind}"] += 1
    return c


def test_oracle_crc_is_pymavlinks():
    for data in (b"", b"123456789", bytes(range(256))):
        assert crc16(data) == ml.x25crc(data).crc
    assert crc16(b"123456789") == 0x6F91  # the CRC-16/MCRF4XX check value


# --------------------------------------------------------------------------------------------------
# Frames

HOSTILE_F32 = [math.nan, -math.nan, math.inf, -math.inf, 3.4028234e38, -3.4028234e38, 1.4e-45, -1.4e-45,
               1.1754942e-38, 0.0, -0.0, 1e-30, 1.0, -1.0, 0.5, 1.5, -0.1]
HOSTILE_F64 = HOSTILE_F32 + [1.7976931348623157e308, 5e-324, -5e-324, 1e300]
# Message types the loop uses (and a few with char fields, arrays, extensions), then any other type.
FOCUS = ["SET_ACTUATOR_CONTROL_TARGET", "ATTITUDE", "ATTITUDE_QUATERNION", "HEARTBEAT", "SET_ATTITUDE_TARGET",
         "STATUSTEXT", "PARAM_SET", "COMMAND_LONG", "SYSTEM_TIME", "ACTUATOR_CONTROL_TARGET", "HIL_ACTUATOR_CONTROLS"]
BY_NAME = {cls.msgname: cls for cls in ml.mavlink_map.values()}
ALL_TYPES = sorted(BY_NAME)


def _int_range(ftype: str) -> tuple[int, int]:
    bits = int("".join(c for c in ftype if c.isdigit()))
    return (0, 2**bits - 1) if ftype.startswith("u") else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)


def _array(rng: random.Random, ftype: str, n: int) -> list:
    """An array field filled from a seeded RNG (one hypothesis draw per array, not per element)."""
    if ftype in ("float", "double"):
        pool = HOSTILE_F32 if ftype == "float" else HOSTILE_F64
        return [rng.choice(pool) if rng.random() < 0.5 else rng.uniform(-1e6, 1e6) for _ in range(n)]
    lo, hi = _int_range(ftype)
    return [rng.choice((lo, hi, 0)) if rng.random() < 0.3 else rng.randint(lo, hi) for _ in range(n)]


@st.composite
def messages(draw, names=None) -> Any:
    """A pymavlink message object of a random type with hostile field values (wrong target ids included).

    Hypothesis draws the type and a seed; the fields come from a RNG with that seed (drawing each of
    hundreds of array elements through hypothesis costs more than the rest of the test)."""
    name = draw(st.sampled_from(names) if names else st.sampled_from(FOCUS) | st.sampled_from(ALL_TYPES))
    cls = BY_NAME[name]
    rng = random.Random(draw(st.integers(0, 2**32)))
    args = []
    for i, ftype in enumerate(cls.fieldtypes):
        n = cls.array_lengths[cls.orders[i]]
        if ftype == "char":
            args.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(0, n or 1))))
        else:
            values = _array(rng, ftype, n or 1)
            args.append(values if n else values[0])
    return cls(*args)


def pack(msg: Any, sysid: int, compid: int, seq: int, version: str = "v2") -> bytes:
    """``msg`` framed by pymavlink's own packer: MAVLink 2, MAVLink 1, or MAVLink 2 signed (a key we never share)."""
    mav = ml.MAVLink(None, sysid, compid)
    mav.seq = seq
    if version == "signed":
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 7
        mav.signing.timestamp = 123456
    return bytes(msg.pack(mav, force_mavlink1=version == "v1"))


@st.composite
def valid_frames(draw, names=None) -> bytes:
    msg = draw(messages(names))
    version = draw(st.sampled_from(["v2", "v2", "signed"] + (["v1"] if type(msg).id < 256 else [])))
    return pack(msg, draw(st.integers(0, 255)), draw(st.integers(0, 255)), draw(st.integers(0, 255)), version)


def _with_crc(header: bytes, payload: bytes, crc_extra: int) -> bytes:
    return header + payload + struct.pack("<H", crc16(header[1:] + payload + bytes([crc_extra])))


@st.composite
def oversized_frames(draw) -> bytes:
    """A known message id with a payload longer than the type's (up to 255 bytes) and a correct CRC."""
    cls = BY_NAME[draw(st.sampled_from(FOCUS))]
    payload = draw(st.binary(min_size=cls.unpacker.size, max_size=255))
    header = struct.pack("<BBBBBBBHB", MAGIC_V2, len(payload), 0, 0, 0, 1, 1, cls.id & 0xFFFF, cls.id >> 16)
    return _with_crc(header, payload, cls.crc_extra)


@st.composite
def unknown_id_frames(draw) -> bytes:
    """A well-formed MAVLink 2 frame (CRC computed as for a real type) of a message id no dialect has."""
    msg_id = draw(st.integers(0, 2**24 - 1).filter(lambda i: i not in ml.mavlink_map))
    payload = draw(st.binary(min_size=1, max_size=64))
    header = struct.pack("<BBBBBBBHB", MAGIC_V2, len(payload), 0, 0, 3, 1, 1, msg_id & 0xFFFF, msg_id >> 16)
    return _with_crc(header, payload, draw(st.integers(0, 255)))


@st.composite
def bad_crc_frames(draw) -> bytes:
    frame = bytearray(draw(valid_frames()))
    signed = frame[0] == MAGIC_V2 and frame[2] & 1
    at = len(frame) - 2 - (SIGNATURE_LEN if signed else 0)
    flip = draw(st.integers(1, 0xFFFF))
    frame[at] ^= flip & 0xFF
    frame[at + 1] ^= flip >> 8
    return bytes(frame)


@st.composite
def bad_flag_frames(draw) -> bytes:
    frame = bytearray(draw(valid_frames()))
    if frame[0] != MAGIC_V2:
        return bytes(frame)
    frame[2] = (frame[2] & 1) | (draw(st.integers(1, 127)) << 1)  # an unknown incompat flag; the length stays
    return bytes(frame)


@st.composite
def truncated_frames(draw) -> bytes:
    frame = draw(valid_frames())
    return frame[: draw(st.integers(1, len(frame) - 1))]


NO_MAGIC = st.binary(min_size=1, max_size=40).map(lambda b: bytes(x for x in b if x not in (MAGIC_V1, MAGIC_V2)) or b"\x00")
PIECES = st.one_of(valid_frames(), valid_frames(), bad_crc_frames(), unknown_id_frames(), bad_flag_frames(),
                   oversized_frames(), truncated_frames(), st.binary(max_size=80), NO_MAGIC)
DATAGRAMS = st.one_of(
    st.lists(PIECES, max_size=8).map(b"".join),
    st.binary(max_size=300),
    st.just(b""),
)


# --------------------------------------------------------------------------------------------------
# a. In process


class Feeder:
    """A raw UDP socket that sends datagrams to an Endpoint and collects what each batch did to it.

    After the datagrams of a batch comes a sentinel (a valid HEARTBEAT from 254/254 with its own sequence
    number); UDP on loopback keeps the order of one socket's datagrams, so once the sentinel is out of
    ``poll()`` everything before it has been handled."""

    def __init__(self, ep: Endpoint, sentinel: Callable[[int], bytes] | None = None):
        self.ep = ep
        self.sentinel = sentinel or (lambda seq: pack(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 254, 254, seq))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.addr = ("127.0.0.1", ep.port)
        self.sentinels = 0
        self.sent = 0

    def close(self) -> None:
        self.sock.close()

    def batch(self, datagrams: list[bytes]) -> tuple[list[Any], Counter]:
        before = Counter(self.ep.stats)
        for d in datagrams:
            self.sock.sendto(d, self.addr)
        self.sent += len(datagrams)
        seq = self.sentinels % 256
        self.sentinels += 1
        self.sock.sendto(self.sentinel(seq), self.addr)
        got: list[Any] = []
        deadline = time.monotonic() + 3.0  # loopback: the sentinel is there in microseconds
        while True:
            assert time.monotonic() < deadline, "the sentinel never came out of poll()"
            if not self.ep.wait(0.5):
                continue
            msgs = self.ep.poll(True)  # must never raise
            for m in msgs:
                if m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) == (254, 254, seq):
                    delta = Counter(self.ep.stats)
                    delta.subtract(before)
                    delta["received"] -= 1
                    return got, +delta
                got.append(m)


@pytest.fixture(scope="module")
def feeder():
    ep = Endpoint(f"udpin:127.0.0.1:{free_udp_port()}", 1, 1, bookkeeping=False).start()
    f = Feeder(ep)
    yield f
    f.close()
    ep.stop()


def check_batch(feeder: Feeder, datagrams: list[bytes]) -> list[tuple[str, bytes]]:
    units = [u for d in datagrams for u in frame_units(d)]
    got, delta = feeder.batch(datagrams)
    assert delta == +expected_counts(units), [k for k, _ in units]
    valid = [u for k, u in units if k == "valid"]
    assert [bytes(m.get_msgbuf()) for m in got] == valid
    for m, frame in zip(got, valid):
        assert m.get_type() == ml.mavlink_map[(frame[7] | frame[8] << 8 | frame[9] << 16) if frame[0] == MAGIC_V2 else frame[5]].msgname
        assert (m.get_srcSystem(), m.get_srcComponent()) == ((frame[5], frame[6]) if frame[0] == MAGIC_V2 else (frame[3], frame[4]))
    return units


def test_endpoint_counts_every_datagram_exactly(feeder):
    """At least 1,500 datagrams (batches of 1 to 4): random bytes, truncated, oversized, bad-CRC, bad-flag,
    MAVLink 1, signed and unknown-id frames, valid frames with hostile values, several frames per datagram."""
    tried = Counter()

    @fuzz_settings(600)
    @given(batch=st.lists(DATAGRAMS, min_size=1, max_size=4))
    def run(batch: list[bytes]) -> None:
        units = check_batch(feeder, batch)
        tried["datagrams"] += len(batch)
        tried.update(k for k, _ in units)

    run()
    print(f"\n[fuzz] endpoint_datagrams: {tried['datagrams']} datagrams, units {dict(tried)}")
    assert tried["datagrams"] >= MIN_TRIED["endpoint_datagrams"]
    assert all(tried[k] > 0 for k in ("valid", *REASONS)), tried


def test_valid_frames_interleaved_with_garbage_are_all_received(feeder):
    """300 datagrams of valid frames between self-delimiting garbage (bytes without a magic byte, whole
    frames with a bad CRC, an unknown id or unknown flags), ending maybe in a truncated frame: every valid
    frame comes out, in order."""
    garbage = st.one_of(NO_MAGIC, bad_crc_frames(), unknown_id_frames(), bad_flag_frames())
    tried = Counter()

    @fuzz_settings(MIN_TRIED["endpoint_interleaved"])
    @given(pairs=st.lists(st.tuples(garbage, valid_frames()), min_size=1, max_size=6),
           tail=st.one_of(st.just(b""), truncated_frames(), garbage))
    def run(pairs, tail) -> None:
        datagram = b"".join(g + v for g, v in pairs) + tail
        units = check_batch(feeder, [datagram])
        valid = [u for k, u in units if k == "valid"]
        # every valid frame we put in is a unit of its own (bad-flag frames made from v1 frames stay valid)
        assert all(v in valid for _, v in pairs)
        tried["datagrams"] += 1
        tried["valid"] += len(pairs)

    run()
    print(f"\n[fuzz] endpoint_interleaved: {dict(tried)}")
    assert tried["datagrams"] >= MIN_TRIED["endpoint_interleaved"]


def test_many_frames_per_datagram_up_to_the_udp_limit(feeder):
    """Datagrams of 2 to ~2,400 frames, up to 65,507 bytes (the IPv4 UDP maximum), valid and not."""
    rng = random.Random(3)
    mav = ml.MAVLink(None, 1, 1)
    att = [mav.attitude_encode(k, math.nan, math.inf, -0.0, 3.4e38, 1e-45, k).pack(mav) for k in range(256)]
    datagrams = []
    for size in (2, 50, 400, 1500, 2400):
        frames = [att[rng.randrange(256)] for _ in range(size)]
        for k in rng.sample(range(size), size // 10):
            frames[k] = frames[k][:-1] + bytes([frames[k][-1] ^ 0x5A])  # a bad CRC every tenth frame
        data = b"".join(frames)
        while len(data) > 65507:
            frames.pop()
            data = b"".join(frames)
        datagrams.append(data)
    datagrams.append(b"\x00" * 65507)
    datagrams.append(((b"\xfd\xff" + b"\x00" * 300) * 217)[:65507])  # 255-byte payloads of message id 0, bad CRC
    for d in datagrams:
        check_batch(feeder, [d])
    assert max(len(d) for d in datagrams) == 65507


# --------------------------------------------------------------------------------------------------
# a'. The same, with a signing key: only frames signed with it, fresh, get through

KEY = bytes(range(100, 132))
OTHER_KEY = bytes(32)
SIGN_EPOCH_S = 1420070400  # MAVLink signing timestamps: 10 us units since 2015-01-01


def now_10us() -> int:
    return int((time.time() - SIGN_EPOCH_S) * 100_000)


def sign_frame(msg: Any, key: bytes, link_id: int, timestamp: int, sysid: int, compid: int, seq: int) -> bytes:
    mav = ml.MAVLink(None, sysid, compid)
    mav.seq = seq
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id, mav.signing.timestamp = link_id, timestamp
    return bytes(msg.pack(mav))


class SigningOracle:
    """The MAVLink signing rules (https://mavlink.io/en/guide/message_signing.html) for a receiver with
    ``KEY``: signature = SHA-256(key + frame up to the signature)[:6]; per stream (link id, system,
    component) a timestamp must be newer than the last accepted; a new stream at most 60 s behind the
    receiver's clock (the wall clock, or the newest accepted timestamp if later)."""

    def __init__(self):
        import hashlib

        self.sha256 = hashlib.sha256
        self.last: dict[tuple[int, int, int], int] = {}
        self.clock = 0

    def judge(self, frame: bytes) -> str | None:
        """None if accepted, else the refusal reason (unsigned, bad_signature, replay)."""
        if frame[0] != MAGIC_V2 or not frame[2] & 1:
            return "unsigned"
        if self.sha256(KEY + frame[:-6]).digest()[:6] != frame[-6:]:
            return "bad_signature"
        stamp = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], frame[5], frame[6])
        clock = max(self.clock, now_10us())
        if stream in self.last and stamp <= self.last[stream] or stream not in self.last and stamp + 6_000_000 < clock:
            return "replay"
        self.last[stream] = stamp
        self.clock = max(self.clock, stamp)
        return None


@st.composite
def signed_pieces(draw, t0: int) -> bytes:
    """Frames for a keyed receiver: signed with its key (fresh, a minute and more old, far future), with
    another key, unsigned, MAVLink 1, a signature block cut or corrupted, plus the usual garbage."""
    msg = draw(messages(FOCUS))
    ids = (draw(st.integers(0, 255)), draw(st.integers(0, 255)), draw(st.integers(0, 255)))
    link = draw(st.integers(0, 3))
    stamp = t0 + draw(st.sampled_from([0, 1, 2, 500, 100_000, -7_000_000, -100_000_000, 2**40]))
    kind = draw(st.sampled_from(["good", "good", "good", "other_key", "unsigned", "v1", "corrupt", "garbage"]))
    if kind == "good":
        return sign_frame(msg, KEY, link, stamp, *ids)
    if kind == "other_key":
        return sign_frame(msg, OTHER_KEY, link, stamp, *ids)
    if kind == "corrupt":
        frame = bytearray(sign_frame(msg, KEY, link, stamp, *ids))
        frame[-draw(st.integers(1, 13))] ^= draw(st.integers(1, 255))
        return bytes(frame)
    if kind == "garbage":
        return draw(PIECES)
    return pack(msg, ids[1], ids[2], ids[0], "v1" if kind == "v1" and type(msg).id < 256 else "v2")


def test_signed_endpoint_passes_only_fresh_frames_signed_with_its_key():
    """200 hypothesis examples of up to 4 datagrams, each on a fresh keyed Endpoint: every frame is
    received, counted as bad data (by reason) or refused by signing (by reason) exactly as the oracles
    say; replays (the same frame twice) and frames of streams far behind are refused."""
    tried = Counter()

    @fuzz_settings(200)
    @given(data=st.data())
    def run(data) -> None:
        t0 = now_10us()
        batch = data.draw(st.lists(st.lists(signed_pieces(t0), min_size=1, max_size=5).map(b"".join), min_size=1, max_size=4))
        if data.draw(st.booleans()):
            batch.append(batch[0])  # the same datagram again: its signed frames are replays now
        oracle = SigningOracle()
        ep = Endpoint(f"udpin:127.0.0.1:{free_udp_port()}", 1, 1, bookkeeping=False, signing_key=KEY).start()
        # The sentinel is a new stream: it must not be more than a minute behind the receiver's clock, which
        # an accepted far-future frame moves (per the specification): stamp it after everything accepted.
        feeder = Feeder(ep, sentinel=lambda seq: sign_frame(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), KEY, 99,
                                                               max(now_10us(), oracle.clock) + 1000 + seq, 254, 254, seq))
        try:
            expected, valid, several = Counter(), [], False
            for d in batch:
                refusals = 0
                for kind, unit in frame_units(d):
                    if kind != "valid":
                        expected["bad_data"] += 1
                        expected[f"bad_data:{kind}"] += 1
                        continue
                    reason = oracle.judge(unit)
                    if reason is None:
                        expected["received"] += 1
                        valid.append(unit)
                    else:
                        refusals += 1
                        expected["signing_refused"] += 1
                        expected[f"signing:{reason}"] += 1
                    tried[reason or "accepted"] += 1
                several |= refusals > 1
            got, delta = feeder.batch(batch)
            if several:  # known bug (test below): the reasons of a datagram's 2nd, 3rd ... refusal are wrong
                tried["datagrams_with_several_refusals"] += 1
                delta = Counter({k: v for k, v in delta.items() if not k.startswith("signing:")})
                expected = Counter({k: v for k, v in expected.items() if not k.startswith("signing:")})
            assert delta == +expected
            assert [bytes(m.get_msgbuf()) for m in got] == valid
        finally:
            feeder.close()
            ep.stop()
        tried["datagrams"] += len(batch)

    run()
    print(f"\n[fuzz] signed_endpoint: {dict(tried)}")
    assert tried["datagrams"] >= 400 and all(tried[k] > 0 for k in ("accepted", "unsigned", "bad_signature", "replay"))


def test_signing_refusals_in_one_datagram_are_counted_by_their_own_reasons():
    ep = Endpoint(f"udpin:127.0.0.1:{free_udp_port()}", 1, 1, bookkeeping=False, signing_key=KEY).start()
    feeder = Feeder(ep, sentinel=lambda seq: sign_frame(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), KEY, 99,
                                                           now_10us() + seq, 254, 254, seq))
    try:
        good = sign_frame(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), KEY, 0, now_10us(), 5, 5, 0)
        _, delta = feeder.batch([good * 3])  # one datagram: the frame, then two replays of it
    finally:
        feeder.close()
        ep.stop()
    assert delta == Counter({"received": 1, "signing_refused": 2, "signing:replay": 2})


# --------------------------------------------------------------------------------------------------
# b. The flight model process under a flood

SIM_STEPS = 2000  # quick.yaml made 20 s long, at 100 Hz (a lockstep step takes ~0.1 ms unflooded)
FLOOD_IN_LOOP = 4000  # datagrams sent once the loop runs; then the flood stops ...
FLOOD_UNTIL_MS = 10_000  # ... or once the sim has published this sample, whichever comes first: the rest of
# the run (>= 1,000 steps) is the margin in which the sim must have read every datagram (checked)
FLOOD_RATE = 20_000  # datagrams per second at most (backpressure may make it less, never more)
COMMANDER = (1, 191)  # the companion: the first peer the sim hears, hence its only commander
SIM_ID = (1, 1)


def _ok_controls(rng: random.Random) -> list[float]:
    return [rng.uniform(0.0, 1.0) for _ in range(4)]


def _one_bad(rng: random.Random, values: list[float]) -> list[float]:
    c = _ok_controls(rng)
    c[rng.randrange(4)] = rng.choice(values)
    return c


def _stranger(rng: random.Random) -> tuple[int, int]:
    return rng.choice([(9, 9), SIM_ID, (255, 190), (1, 190), (2, 191), (0, 0), (1, 0), (rng.randrange(2, 256), 191)])


# The bad kinds of SET_ACTUATOR_CONTROL_TARGET: name -> (the refusal reason the sim must give, a maker
# rng -> (source ids, (target system, target component), group_mlx, controls[0..3])). Each kind breaks
# exactly one rule, so its reason does not depend on the order of the checks. Add a kind here.
BAD_COMMANDS: dict[str, tuple[str, Callable[[random.Random], tuple]]] = {
    "nan_control": ("non_finite", lambda r: (COMMANDER, SIM_ID, 0, _one_bad(r, [math.nan, -math.nan]))),
    "inf_control": ("non_finite", lambda r: (COMMANDER, (1, r.choice([0, 1])), 0, _one_bad(r, [math.inf, -math.inf]))),
    "above_one": ("out_of_range", lambda r: (COMMANDER, SIM_ID, 0, _one_bad(r, [1.0001, 1.5, 2.0, 3.4e38, 1e10]))),
    "below_zero": ("out_of_range", lambda r: (COMMANDER, SIM_ID, 0, _one_bad(r, [-1.4e-45, -1e-30, -0.1, -1.0, -3.4e38]))),
    "wrong_target_system": ("wrong_target", lambda r: (COMMANDER, (r.choice([0, 2, 3, 255]), 1), 0, _ok_controls(r))),
    "wrong_target_component": ("wrong_target", lambda r: (COMMANDER, (1, r.choice([2, 50, 191, 255])), 0, _ok_controls(r))),
    "wrong_group": ("wrong_group", lambda r: (COMMANDER, SIM_ID, r.choice([1, 2, 3, 255]), _ok_controls(r))),
    # A valid command from a stranger: refused by the commander allow-list (default: the first peer heard,
    # commit 11c612d); before it landed such a command was obeyed. With --signing-key-file the sim would
    # refuse it earlier still, as unsigned. A valid command *spoofing* the commander's ids is obeyed without
    # signing (MAVLink ids are not authenticated): not a case for this test.
    "stranger_valid": ("not_allowed", lambda r: (_stranger(r), SIM_ID, 0, _ok_controls(r))),
    "stranger_bad": ("not_allowed", lambda r: (_stranger(r), (r.randrange(256), r.randrange(256)), r.randrange(256),
                                               _one_bad(r, [math.nan, math.inf, 2.0, -1.0]))),
}


def expected_refusal(src: tuple[int, int], target: tuple[int, int], group: int, controls) -> str | None:
    """The sim's documented rule (aismc_sitl/flight_model.py): commander, target, group, then controls[0..3]."""
    if src != COMMANDER:
        return "not_allowed"
    if target[0] != SIM_ID[0] or target[1] not in (SIM_ID[1], 0):
        return "wrong_target"
    if group != 0:
        return "wrong_group"
    for v in controls[:4]:
        if not math.isfinite(v):
            return "non_finite"
        if not 0.0 <= v <= 1.0:
            return "out_of_range"
    return None


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def bad_command_frame(rng: random.Random, kind: str, seq: int) -> bytes:
    _, make = BAD_COMMANDS[kind]
    src, target, group, controls = make(rng)
    time_usec = rng.choice([10_000 * rng.randrange(SIM_STEPS), rng.getrandbits(64), 0])  # often a real sample's time
    tail = [rng.choice([0.0, math.nan, math.inf, 5.0]) for _ in range(4)]  # controls[4..7]: not looked at
    msg = ml.MAVLink_set_actuator_control_target_message(time_usec, group, target[0], target[1], controls + tail)
    return pack(msg, src[0], src[1], seq, rng.choice(["v2", "v2", "v1", "signed"]))


# Valid messages that are not commands (the sim counts them by type); never a HEARTBEAT: it would make
# the fuzzer the sim's peer if it came first.
def other_message_frame(rng: random.Random, seq: int) -> bytes:
    mav = ml.MAVLink(None)
    msg = rng.choice([
        lambda: mav.attitude_encode(rng.getrandbits(32), math.nan, math.inf, -math.inf, 3.4e38, -0.0, 1.4e-45),
        lambda: mav.param_set_encode(1, 1, b"RATE_RLL_P", math.nan, 9),
        lambda: mav.command_long_encode(1, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0),  # arm/disarm, force
        lambda: mav.set_attitude_target_encode(0, 1, 1, 0, [math.nan, 0.0, 0.0, 0.0], 0, 0, 0, 2.0),
        lambda: mav.hil_actuator_controls_encode(0, [1.0] * 16, 0, 0),
    ])()
    return pack(msg, *_stranger(rng), seq, rng.choice(["v2", "v1", "signed"]))


def garbage_piece(rng: random.Random, kinds: list[str]) -> bytes:
    base = bad_command_frame(rng, rng.choice(kinds), rng.randrange(256))
    kind = rng.randrange(6)
    if kind == 0:
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 200)))
    if kind == 1:
        return base[: rng.randint(1, len(base) - 1)]  # truncated
    if kind == 2:
        return base[:-2] + bytes([base[-2] ^ 0xFF, base[-1]])  # bad CRC; signed: a bad signature, still valid here
    if kind == 3:
        msg_id = rng.choice([42424, 9999, 2**24 - 1, 300, 255])
        payload = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 60)))
        header = struct.pack("<BBBBBBBHB", MAGIC_V2, len(payload), 0, 0, 0, 1, 191, msg_id & 0xFFFF, msg_id >> 16)
        return _with_crc(header, payload, rng.randrange(256))  # unknown id (255 and 300 are not in common either)
    if kind == 4 and base[0] == MAGIC_V2:
        return base[:2] + bytes([base[2] | 0x80]) + base[3:]  # an incompatibility flag nobody knows
    return bytes(b for b in (rng.getrandbits(8) for _ in range(80)) if b not in (MAGIC_V1, MAGIC_V2))


@dataclass
class FloodItem:
    datagram: bytes
    endpoint: Counter  # what the sim's Endpoint must count for it (received, bad_data:<reason>)
    refused: Counter  # refusal reason -> commands
    others: Counter  # message type -> count


def classify(datagram: bytes, commander_known: bool) -> FloodItem | None:
    """The expected effect of ``datagram`` on the sim, by the oracle framer and the documented rules;
    None if it holds something the sim would act on (a HEARTBEAT, an acceptable command) or, before the
    commander is known, a command from the commander's ids (refused then as not_allowed, later for its
    content: which one depends on timing)."""
    units = frame_units(datagram)
    refused, others = Counter(), Counter()
    parser = ml.MAVLink(None)
    for kind, unit in units:
        if kind != "valid":
            continue
        (msg,) = parser.parse_buffer(bytearray(unit))
        name = msg.get_type()
        if name == "HEARTBEAT":
            return None
        if name == "SET_ACTUATOR_CONTROL_TARGET":
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if src == COMMANDER and not commander_known:
                return None
            reason = expected_refusal(src, (msg.target_system, msg.target_component), msg.group_mlx,
                                      [_f32(c) for c in msg.controls])
            if reason is None:
                return None
            refused[reason] += 1
        else:
            others[name] += 1
    return FloodItem(datagram, expected_counts(units), refused, others)


def flood_pool(seed: int, n: int, commander_known: bool) -> list[FloodItem]:
    """``n`` datagrams: bad commands, other messages and garbage, alone or several to a datagram. Before
    the sim has heard its peer (``commander_known`` False) nobody may command, so only strangers' commands."""
    rng = random.Random(seed)
    kinds = sorted(k for k in BAD_COMMANDS if commander_known or BAD_COMMANDS[k][0] == "not_allowed")
    pool: list[FloodItem] = []
    seq = 0
    while len(pool) < n:
        pieces = []
        for _ in range(rng.choice([1, 1, 1, 2, 3, 8])):
            seq = (seq + 1) % 256
            roll = rng.random()
            if roll < 0.45:
                pieces.append(bad_command_frame(rng, rng.choice(kinds), seq))
            elif roll < 0.55:
                pieces.append(other_message_frame(rng, seq))
            else:
                pieces.append(garbage_piece(rng, kinds))
        item = classify(b"".join(pieces), commander_known)
        if item is not None:
            pool.append(item)
    return pool


def udp_socket_row(port: int, inode: str | None = None, any_address: bool = False) -> tuple[str, int, int] | None:
    """(inode, rx_queue bytes, drops) of the UDP socket bound to 127.0.0.1:``port`` (or any address:``port``)
    from Linux /proc/net/udp."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    want = f"0100007F:{port:04X}"
    for line in lines:
        f = line.split()
        if (f[1] == want or (any_address and f[1].endswith(f":{port:04X}"))) and (inode is None or f[9] == inode):
            return f[9], int(f[4].split(":")[1], 16), int(f[-1])
    return None


@dataclass
class FloodReport:
    sent: int = 0
    sent_before_peer: int = 0
    seconds: float = 0.0
    waits: int = 0
    drops: int | None = None
    drained: bool = False
    endpoint: Counter = field(default_factory=Counter)
    refused: Counter = field(default_factory=Counter)
    others: Counter = field(default_factory=Counter)
    kinds: Counter = field(default_factory=Counter)


def wait_bound(port: int, sim: subprocess.Popen) -> str:
    """The inode of the sim's socket once it is bound: seen twice in /proc/net/udp with one inode, so not
    the short-lived socket the sim binds first to probe the port."""
    deadline = time.monotonic() + 30.0
    while sim.poll() is None and time.monotonic() < deadline:
        first = udp_socket_row(port)
        time.sleep(0.05)
        second = udp_socket_row(port)
        if first is not None and second is not None and first[0] == second[0]:
            return first[0]
    raise AssertionError("the sim never bound its port")


def flood(port: int, inode: str, sim: subprocess.Popen, pools: tuple[list[FloodItem], list[FloodItem]],
          start_companion: Callable[[], None]) -> FloodReport:
    """Flood 127.0.0.1:``port`` until the sim has published sample FLOOD_UNTIL_MS (or has exited).

    Phase 1, until the first ATTITUDE reaches us (the sim sends to every address it heard from, us
    included): only commands from strangers, since the commander is not known yet; the companion is
    started after the first 500 datagrams, so the sim waits for its peer under the flood. Phase 2: every
    kind, FLOOD_IN_LOOP datagrams (or until sample FLOOD_UNTIL_MS). Backpressure: never more than a quarter of the socket's receive buffer queued, so the kernel
    drops nothing and every datagram's effect can be counted exactly."""
    rep = FloodReport()
    deadline = time.monotonic() + 30.0
    started = False
    limit = int(Path("/proc/sys/net/core/rmem_default").read_text()) // 4
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    addr = ("127.0.0.1", port)
    phase, i, newest_ms = 0, 0, -1
    t0 = time.monotonic()
    try:
        while sim.poll() is None and time.monotonic() < deadline:
            for _ in range(8):
                item = pools[phase][i % len(pools[phase])]
                i += 1
                sock.sendto(item.datagram, addr)
                rep.sent += 1
                rep.sent_before_peer += phase == 0
                rep.endpoint.update(item.endpoint)
                rep.refused.update(item.refused)
                rep.others.update(item.others)
            row = udp_socket_row(port, inode)
            rep.drops = row[2] if row else rep.drops
            while row is not None and row[1] > limit and sim.poll() is None:
                rep.waits += 1
                time.sleep(0.0002)
                row = udp_socket_row(port, inode)
            while True:  # what the sim sent us: how far it has got
                try:
                    data = sock.recv(65535)
                except BlockingIOError:
                    break
                for kind, unit in frame_units(data):
                    if kind == "valid" and unit[0] == MAGIC_V2 and unit[7:10] == b"\x1e\x00\x00":  # ATTITUDE
                        phase = 1
                        newest_ms = max(newest_ms, struct.unpack("<I", (unit[10:10 + unit[1]] + bytes(4))[:4])[0])
            if newest_ms >= FLOOD_UNTIL_MS or rep.sent - rep.sent_before_peer >= FLOOD_IN_LOOP:
                break
            if not started and rep.sent >= 500:
                start_companion()
                started = True
            pause = t0 + rep.sent / FLOOD_RATE - time.monotonic()
            if pause > 0:
                time.sleep(pause)
        rep.seconds = time.monotonic() - t0
        # Every datagram was queued or dropped in sendto, so the drop count is final. And the sim must read
        # the queue empty while it still runs: then it has handled every datagram we sent.
        row = udp_socket_row(port, inode)
        while row is not None and row[1] > 0 and sim.poll() is None:
            time.sleep(0.0005)
            row = udp_socket_row(port, inode)
        rep.drained = row is not None and row[1] == 0
        rep.drops = row[2] if row else rep.drops
    finally:
        sock.close()
    return rep


def run_sim_and_companion(out: Path, pools=None) -> tuple[int, str, dict, FloodReport | None]:
    port = free_udp_port()
    common = [str(QUICK), "--set", f"duration_s={SIM_STEPS // 100}"]
    sim = subprocess.Popen([sys.executable, "-m", "aismc_sitl.cli", "sim", *common, "--connect", f"udpin:127.0.0.1:{port}",
                            "--clock", "lockstep", "--lockstep-timeout", "5", "--out", str(out / "sim")],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs = [sim]

    def start_companion() -> None:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "aismc_sitl.cli", "companion", *common, "--connect", f"udpout:127.0.0.1:{port}",
             "--out", str(out / "companion")], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))

    report = None
    try:
        inode = wait_bound(port, sim)
        if pools is not None:
            report = flood(port, inode, sim, pools, start_companion)
        else:
            start_companion()
        sim_out, sim_err = sim.communicate(timeout=60)
        _, comp_err = procs[1].communicate(timeout=30)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    assert sim.returncode == 0, sim_err
    assert procs[1].returncode == 0, comp_err
    lines = [json.loads(x) for x in sim_out.splitlines() if x.strip()]
    assert lines[-1]["event"] == "end" and lines[-1]["status"] == "completed", lines[-1]
    return sim.returncode, sim_err, json.loads((out / "sim" / "vehicle_summary.json").read_text()), report


@pytest.mark.skipif(not Path("/proc/net/udp").exists(), reason="the flood's backpressure reads Linux /proc/net/udp")
def test_flooded_flight_model_refuses_everything_and_flies_the_same_trajectory(tmp_path):
    """At least 3,000 datagrams (1,000 of them, usually 4,000, during the loop; up to 20,000/s) at the sim's port during a
    lockstep run (quick.yaml made 20 s long: 2,000 steps) with a real
    companion: every bad command refused and counted by reason, every garbage frame counted by reason,
    every other message counted by type, and vehicle.csv (and companion.csv) byte for byte the unflooded run's."""
    _, _, clean, _ = run_sim_and_companion(tmp_path / "clean")
    pools = (flood_pool(1, 400, commander_known=False), flood_pool(2, 1600, commander_known=True))
    _, _, s, rep = run_sim_and_companion(tmp_path / "flooded", pools)
    rate = rep.sent / rep.seconds if rep.seconds else 0.0
    print(f"\n[fuzz] sim_flood: {rep.sent} datagrams ({rep.sent_before_peer} before the peer) in {rep.seconds:.2f} s "
          f"= {rate:.0f}/s, backpressure waits {rep.waits}, drops {rep.drops}, drained {rep.drained}; refused {dict(rep.refused)}; "
          f"garbage {dict(rep.endpoint)}; others {dict(rep.others)}")
    assert rep.sent >= MIN_TRIED["sim_flood"] and rep.sent - rep.sent_before_peer >= 1000
    assert rep.drops == 0, "the kernel dropped datagrams: the counts below cannot be exact"
    assert rep.drained, "the sim ended with datagrams of ours unread"
    assert (tmp_path / "flooded" / "sim" / "vehicle.csv").read_bytes() == (tmp_path / "clean" / "sim" / "vehicle.csv").read_bytes()
    assert (tmp_path / "flooded" / "companion" / "companion.csv").read_bytes() == (
        tmp_path / "clean" / "companion" / "companion.csv").read_bytes()
    assert s["status"] == "completed" and s["steps"] == SIM_STEPS and s["lockstep"]["timeouts"] == 0
    commands = s["commands"]
    assert commands["accepted"] == commands["applied"] == SIM_STEPS == clean["commands"]["accepted"]
    assert commands["refused"] == {r: rep.refused.get(r, 0) for r in commands["refused"]}
    assert set(rep.refused) <= set(commands["refused"])  # every reason we expect is one the sim has
    assert all(rep.refused[BAD_COMMANDS[k][0]] > 0 for k in BAD_COMMANDS)
    assert commands["received"] == SIM_STEPS + sum(rep.refused.values())
    expected_bad = {k.split(":", 1)[1]: v for k, v in rep.endpoint.items() if k.startswith("bad_data:")}
    assert s["endpoint"]["bad_data_by_reason"] == expected_bad
    assert s["endpoint"]["bad_data"] == rep.endpoint["bad_data"]
    assert s["endpoint"]["received"] - clean["endpoint"]["received"] - rep.endpoint["received"] == (
        s["peer_heartbeats"] - clean["peer_heartbeats"])  # the rest: the companion's heartbeats (wall-timed)
    assert s["other_messages"] == dict(rep.others)
    assert s["peer"] == clean["peer"] == {"system": 1, "component": 191, "type": ml.MAV_TYPE_ONBOARD_CONTROLLER}


# --------------------------------------------------------------------------------------------------
# c. The companion process against a fake vehicle


class FakeVehicle(Vehicle):
    """The bare pymavlink ``udpin`` vehicle of tests/test_companion.py, with the handshake done here."""

    def handshake(self, proc: subprocess.Popen) -> tuple[str, int]:
        """Wait for the companion's HEARTBEAT, answer, read its ready line; the companion's address."""
        self.recv("HEARTBEAT")
        self.heartbeat()
        ready, _, _ = select.select([proc.stdout], [], [], TIMEOUT_S)
        assert ready, "the companion printed nothing"
        assert json.loads(proc.stdout.readline())["event"] == "ready"
        (address,) = self.conn.clients  # a udpin connection answers every address it heard from: only this one
        return address


def start_companion(port: int, out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "aismc_sitl.cli", "companion", str(QUICK), "--connect", f"udpout:127.0.0.1:{port}",
         "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


# Who sends to the companion besides its vehicle (1/1): other systems and components, a GCS, broadcast
# ids, and the companion's own ids (1/191, which it must ignore outright). Not 1/1: a spoofed vehicle is
# the vehicle, for lack of signing.
COMPANION_STRANGERS = [(2, 1), (1, 2), (1, 0), (255, 190), (0, 0), (200, 1), (1, 191)]
COMPANION_ID = (1, 191)
NON_FINITE_OR_HUGE = [math.nan, -math.nan, math.inf, -math.inf, 3.4028234e38, -3.4028234e38]


@dataclass
class CompanionExpect:
    endpoint: Counter = field(default_factory=Counter)
    sources: Counter = field(default_factory=Counter)  # "s/c" -> valid frames (not the companion's own ids)
    heartbeats: set = field(default_factory=set)
    setpoints: Counter = field(default_factory=Counter)  # received, ignored, rejected
    datagrams: int = 0


def companion_flood_datagram(rng: random.Random, seqs: Counter, k: int, expect: CompanionExpect) -> bytes:
    """One datagram of stranger traffic and garbage for the companion; its effect added to ``expect``."""
    pieces = []
    for _ in range(rng.choice([1, 1, 2, 4])):
        src = rng.choice(COMPANION_STRANGERS)
        seq = seqs[src] % 256  # each source's frames in sequence: no duplicates, gaps only for broken frames
        seqs[src] += 1
        roll = rng.randrange(6)
        if roll <= 1:  # an ATTITUDE with hostile values, often as new as (or newer than) the vehicle's next sample
            values = [rng.choice(HOSTILE_F32) for _ in range(6)]
            values[rng.randrange(6)] = rng.choice(NON_FINITE_OR_HUGE)
            msg = ml.MAVLink_attitude_message(rng.choice([10 * k, 10 * k + 5, 10 * k + 10, 2**32 - 1, 0]), *values)
        elif roll == 2:  # "the vehicle has powered off", from someone else
            msg = ml.MAVLink_heartbeat_message(ml.MAV_TYPE_QUADROTOR, 3, 0, 0, ml.MAV_STATE_POWEROFF, 3)
        elif roll == 3:  # setpoints the companion must refuse or ignore (a valid one from anyone would be obeyed)
            q = rng.choice([[math.nan, 0.0, 0.0, 0.0], [0.0] * 4, [math.inf, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
            mask = rng.choice([0, 0x80]) if q != [1.0, 0.0, 0.0, 0.0] else 0x80
            target = rng.choice([COMPANION_ID, COMPANION_ID, (1, 1), (2, 191)])
            msg = ml.MAVLink_set_attitude_target_message(0, target[0], target[1], mask, q, 0.0, 0.0, 0.0, 0.5)
        elif roll == 4:
            msg = ml.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [math.nan] * 8)
        else:
            pieces.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 120))))
            continue
        frame = pack(msg, src[0], src[1], seq, rng.choice(["v2", "v2", "v1", "signed"]))
        damage = rng.randrange(5)
        if damage == 0:
            frame = frame[: rng.randint(1, len(frame) - 1)]
        elif damage == 1 and not (frame[0] == MAGIC_V2 and frame[2] & 1):
            frame = frame[:-1] + bytes([frame[-1] ^ 0x55])
        pieces.append(frame)
    datagram = b"".join(pieces)
    units = frame_units(datagram)
    expect.endpoint.update(expected_counts(units))
    expect.datagrams += 1
    parser = ml.MAVLink(None)
    for kind, unit in units:
        if kind != "valid":
            continue
        (msg,) = parser.parse_buffer(bytearray(unit))
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == COMPANION_ID:
            continue  # its own ids: dropped before any bookkeeping
        assert src != (1, 1), "a frame that looks like the vehicle's came out of the garbage"
        expect.sources[f"{src[0]}/{src[1]}"] += 1
        name = msg.get_type()
        if name == "HEARTBEAT":
            expect.heartbeats.add(f"{src[0]}/{src[1]}")
        elif name == "SET_ATTITUDE_TARGET" and (msg.target_system, msg.target_component) == COMPANION_ID:
            expect.setpoints["received"] += 1
            expect.setpoints["ignored" if msg.type_mask & 0x80 else "rejected"] += 1
    return datagram


@pytest.mark.skipif(not Path("/proc/net/udp").exists(), reason="reads the kernel's drop counter from /proc/net/udp")
def test_companion_ignores_strangers_and_garbage_and_answers_its_vehicle_exactly(tmp_path):
    """150 samples from the vehicle, each after 8 datagrams (at least 1,000 in all) of garbage and stranger
    traffic (NaN / inf / huge ATTITUDE newer than the vehicle's, POWEROFF heartbeats, bad setpoints) from the
    vehicle's socket and from another socket: every command is the oracle's, bit for bit, and finite; the
    summary counts every stranger's frames and every garbage frame by reason; the run ends on the vehicle's
    POWEROFF only."""
    port = free_udp_port()
    vehicle = FakeVehicle(port)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    proc = start_companion(port, tmp_path)
    rng = random.Random(11)
    seqs: Counter = Counter()
    expect = CompanionExpect()
    oracle = Oracle(resolve_spec(QUICK, None, None, None))
    try:
        addr = vehicle.handshake(proc)
        inode = udp_socket_row(addr[1], any_address=True)
        n = 150
        for k in range(n):
            for _ in range(8):
                data = companion_flood_datagram(rng, seqs, k, expect)
                (stranger if rng.random() < 0.5 else vehicle.conn.port).sendto(data, addr)
            att = sample(k)
            vehicle.mav.attitude_send(10 * k, *att)
            cmd = vehicle.recv("SET_ACTUATOR_CONTROL_TARGET")
            assert cmd.time_usec == 10_000 * k
            assert list(cmd.controls) == oracle.step(10 * k, att), f"sample {k}"
        row = udp_socket_row(addr[1], any_address=True)
        drops = row[2] if row else None
        vehicle.heartbeat(ml.MAV_STATE_POWEROFF)
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        stranger.close()
        vehicle.close()
    print(f"\n[fuzz] companion_flood: {expect.datagrams} datagrams, drops {drops}, endpoint {dict(expect.endpoint)}, "
          f"sources {dict(expect.sources)}, setpoints {dict(expect.setpoints)}")
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert inode is not None and drops == 0
    assert expect.datagrams >= MIN_TRIED["companion_flood"]
    assert all(math.isfinite(c) for cmd in vehicle.commands for c in cmd.controls)
    summary = json.loads((tmp_path / "companion_summary.json").read_text())
    assert summary["exit"] == "poweroff"
    link = summary["link"]
    assert link["attitude_received"] == link["attitude_processed"] == link["commands_sent"] == n
    assert link["duplicates"] == link["stale_dropped"] == link["skipped_not_newest"] == 0
    assert link["vehicle_heartbeats"] == 2  # the handshake's and the POWEROFF
    assert summary["reference"]["mode"] == "scenario"
    assert {k: link[f"setpoints_{k}"] for k in ("received", "ignored", "rejected")} == {
        k: expect.setpoints[k] for k in ("received", "ignored", "rejected")}
    received = {k: v["received"] for k, v in summary["sources"].items()}
    assert received == {"1/1": n + 2, **expect.sources}
    assert sorted(summary["other_heartbeats"]) == sorted(expect.heartbeats)
    ep = summary["endpoint"]
    assert {k: v for k, v in ep.items() if k.startswith("bad_data")} == {
        k: v for k, v in expect.endpoint.items() if k.startswith("bad_data")}
    assert ep["received"] == n + 2 + expect.endpoint["received"]


HOSTILE_VEHICLE = [("roll", math.nan), ("yawspeed", math.inf), ("pitch", -math.inf), ("pitch", math.inf),
                   ("roll", 3.4028234e38), ("rollspeed", -3.4028234e38), ("yaw", 1.4e-45)]
# Found by this suite and fixed: a +-inf pitch reached the controller and its ValueError (math domain error in
# controller/kinematics.py euler_rates) crashed the companion; a NaN / inf sample was answered with a finite
# command computed from it. The companion now refuses non-finite samples (attitude_non_finite).
ATTITUDE_FIELDS = ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")


@pytest.fixture(scope="module", params=HOSTILE_VEHICLE, ids=lambda c: f"{c[0]}={c[1]!r}")
def hostile_run(request, tmp_path_factory) -> dict:
    """The vehicle's own ATTITUDE with one hostile field (sample 3), after 3 good samples and before 2 more."""
    case = request.param
    out = tmp_path_factory.mktemp("hostile")
    port = free_udp_port()
    vehicle = FakeVehicle(port)
    proc = start_companion(port, out)
    answered = []
    try:
        vehicle.handshake(proc)
        for k in range(6):
            att = list(sample(k))
            if k == 3:
                att[ATTITUDE_FIELDS.index(case[0])] = case[1]
            vehicle.mav.attitude_send(10 * k, *att)
            refused = k == 3 and not math.isfinite(case[1])  # expected unanswered: do not wait long for it
            msg, deadline = None, time.monotonic() + (0.3 if refused else TIMEOUT_S)
            while msg is None and time.monotonic() < deadline:  # the answer, or the companion's exit
                msg = vehicle.conn.recv_match(type="SET_ACTUATOR_CONTROL_TARGET", blocking=True, timeout=0.05)
                if msg is None and proc.poll() is not None:
                    msg = vehicle.conn.recv_match(type="SET_ACTUATOR_CONTROL_TARGET", blocking=True, timeout=0.05)
                    break
            if msg is None:
                if refused and proc.poll() is None:
                    continue
                break
            vehicle.commands.append(msg)
            answered.append(msg.time_usec // 10_000)
        if proc.poll() is None:
            vehicle.heartbeat(ml.MAV_STATE_POWEROFF)
        _, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        vehicle.close()
    summary = json.loads((out / "companion_summary.json").read_text())
    print(f"\n[fuzz] vehicle ATTITUDE {case[0]}={case[1]!r}: exit {summary['exit']}, samples answered {answered}")
    return {"case": case, "commands": vehicle.commands, "answered": answered, "summary": summary, "err": err,
            "rc": proc.returncode}


def test_hostile_attitude_from_the_vehicle_never_yields_a_non_finite_command(hostile_run):
    """NaN, inf, +-3.4e38 or a denormal in one field of the vehicle's ATTITUDE: no command ever holds a
    non-finite control, the good samples before it are answered, and the run ends with its summary written."""
    assert all(math.isfinite(c) for cmd in hostile_run["commands"] for c in cmd.controls)
    assert hostile_run["answered"][:3] == [0, 1, 2]
    assert hostile_run["rc"] == hostile_run["summary"]["exit_code"]


def test_hostile_attitude_from_the_vehicle_does_not_crash_the_companion(hostile_run):
    assert "Traceback" not in hostile_run["err"]
    assert hostile_run["summary"]["exit"] in ("poweroff", "controller_fault"), hostile_run["summary"]["message"]


def test_non_finite_attitude_is_not_answered_and_finite_is(hostile_run):
    """A sample with a non-finite field gets no command (nothing computed from it reaches the rotors); a
    finite one, however large, is answered and the run goes on."""
    field_, value = hostile_run["case"]
    if math.isfinite(value):
        assert hostile_run["answered"] == [0, 1, 2, 3, 4, 5] and hostile_run["summary"]["exit"] == "poweroff"
    else:
        assert hostile_run["answered"] == [0, 1, 2, 4, 5] and hostile_run["summary"]["exit"] == "poweroff"
        assert hostile_run["summary"]["link"]["attitude_non_finite"] == 1
