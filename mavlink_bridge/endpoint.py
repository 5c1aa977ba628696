"""A MAVLink endpoint: a pymavlink connection string, opened on ``start()``, with counters and a tlog.

Nothing connects in ``__init__``. ``poll`` drains what has arrived without blocking; ``wait`` blocks on the
socket up to a timeout. Garbage (bytes that do not parse, bad CRC, unknown message ids) never reaches the
caller: it is counted in ``stats`` by reason. Every message sent and received is appended to the tlog
(8-byte big-endian microsecond timestamp + the raw MAVLink frame, the format of ``mavlogdump.py``).

Fast path. pymavlink spends most of a loopback round trip in its generic per-message code (header
objects, a byte-wise parser state machine, per-message bookkeeping), not on the socket. So every message
type without ``char`` fields is framed and checked by a :class:`MessageCodec` instead: one pre-compiled
struct per type, pymavlink's own CRC function (``mcrf4xx``, fastcrc) and ``crc_extra``. The frames are
byte for byte those of ``MAVLink.send`` (same sequence numbers, MAVLink 2 trailing-zero truncation,
CRC), and a received datagram takes the fast path only if it is a run of whole, unsigned MAVLink 2
frames of known ids whose CRCs all check; anything else (garbage, signed or MAVLink 1 frames, STATUSTEXT)
goes through pymavlink's parser exactly as before. What the caller gets is a genuine pymavlink message
object either way. Signing, a ``send_callback`` or a MAVLink 1 dialect switch the fast path off.

Signing (``signing_key``, :mod:`mavlink_bridge.signing`): everything sent is signed, and a received frame
that is unsigned, wrongly signed or a replay never reaches the caller; it is counted in ``stats`` as
``signing:<reason>`` (and ``signing_refused``), not as bad data.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import operator
import os
import select
import socket
import struct
import sys
import time
from collections import Counter
from typing import Any, Callable, Iterator

# MAVLink 2 on every link we open: pymavlink picks the v2.0 dialect only when MAVLINK20 is set.
os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from .signing import Guard, enable  # noqa: E402

__all__ = ["Endpoint", "EndpointError", "MessageCodec", "parse_url", "profile_from_env", "PROFILE_ENV", "is_loopback",
           "warn_if_exposed"]

PROFILE_ENV = "AISMC_SITL_PROFILE_DIR"  # set to a folder: each loop process writes <role>.pstats there

_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")
_HEADER_MIN = 8  # MAVLink v1 header + 2: the parser's initial expected length
_UDP_MAX = 65535
_AGAIN = (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED)  # what mavutil's UDP recv reads as "nothing"

# MAVLink 2 framing (https://mavlink.io/en/guide/serialization.html): magic 0xFD, payload length,
# incompat flags, compat flags, seq, sysid, compid, msgid (24 bit, little endian), payload, CRC-16/MCRF4XX
# over everything after the magic plus the message's crc_extra byte.
_MAGIC_V2 = 0xFD
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_HEADER_V2_LEN = 10
_CRC = struct.Struct("<H")
_STAMP = struct.Struct(">Q")


@contextlib.contextmanager
def profile_from_env(role: str) -> Iterator[None]:
    """cProfile the block into ``$AISMC_SITL_PROFILE_DIR/<role>.pstats`` when that variable is set.

    The flight model (``sim``) and the companion (``companion``) wrap their run in it, so a benchmark can
    profile both processes of a launcher run (``benchmarks/bench_mavlink.py --profile``). Unset: nothing.
    """
    folder = os.environ.get(PROFILE_ENV)
    if not folder:
        yield
        return
    import cProfile  # only when a profile is asked for: the profiler stays out of every other run

    profiler = cProfile.Profile()
    profiler.enable()
    try:
        yield
    finally:
        profiler.disable()
        os.makedirs(folder, exist_ok=True)
        profiler.dump_stats(os.path.join(folder, f"{role}.pstats"))


def _dialect_crc(dialect: Any) -> Callable[[bytes, int], int]:
    """pymavlink's CRC-16/MCRF4XX as ``crc(data, start) -> int``: fastcrc when pymavlink uses it."""
    fast = getattr(dialect, "mcrf4xx", None)
    if fast is not None:
        return fast
    x25 = dialect.x25crc

    def slow(data: bytes, start: int) -> int:
        c = x25()
        c.crc = start
        c.accumulate(bytes(data))
        return c.crc

    return slow


class MessageCodec:
    """One MAVLink 2 message type framed and checked with pre-compiled structs, as pymavlink does it.

    ``frame(payload, seq, sysid, compid)`` returns what ``MAVLink.send`` writes for that payload (trailing
    zero bytes of the payload dropped, at least one kept; CRC with ``crc_extra``). ``payload(msg)`` packs
    a message object's fields (wire order, arrays flattened); ``pack(msg, seq, sysid, compid)`` is both,
    leaving ``msg`` as pymavlink's ``pack`` leaves it; ``decode(buf, start, end, crc)`` builds the
    pymavlink message object ``MAVLink.decode`` would build from a checked frame. Message types with
    ``char`` fields have no codec (:meth:`for_class` returns None): their string handling stays pymavlink's.
    """

    __slots__ = ("cls", "msg_id", "crc_extra", "unpacker", "size", "_get", "_arrays", "_plan", "_identity",
                 "_scalars", "_tail_arrays", "_id_lo", "_id_hi", "_crc")

    def __init__(self, cls: Any, crc: Callable[[bytes, int], int]):
        if "char" in cls.fieldtypes:
            raise ValueError(f"{cls.msgname}: char fields are left to pymavlink")
        self.cls = cls
        self.msg_id = cls.id
        self.crc_extra = bytes((cls.crc_extra,))
        self.unpacker = cls.unpacker  # wire order (fields sorted by type size), arrays inline
        self.size = cls.unpacker.size
        self._id_lo, self._id_hi = cls.id & 0xFFFF, cls.id >> 16
        self._crc = crc
        names = cls.ordered_fieldnames
        lengths = cls.lengths  # per wire-order field: 1 or the array length
        get = operator.attrgetter(*names)
        self._get = get if len(names) > 1 else (lambda m: (get(m),))
        self._arrays = tuple((i, n) for i, n in enumerate(lengths) if n > 1)
        starts = [sum(lengths[:i]) for i in range(len(lengths))]
        # declaration order -> (start, None) for a scalar, (start, stop) for an array, in the flat tuple
        self._plan = tuple((starts[o], None if lengths[o] == 1 else starts[o] + lengths[o]) for o in cls.orders)
        self._identity = not self._arrays and list(cls.orders) == list(range(len(names)))
        # Declared scalars first, then the arrays (the usual layout: arrays last or extensions): the
        # arguments are one itemgetter of the scalars plus a slice per array, no per-field loop.
        scalars = [a for a, b in self._plan if b is None]
        arrays_at = [i for i, (a, b) in enumerate(self._plan) if b is not None]
        tail = bool(arrays_at) and arrays_at == list(range(len(scalars), len(self._plan))) and len(scalars) > 1
        self._scalars = operator.itemgetter(*scalars) if tail else None
        self._tail_arrays = tuple(slice(a, b) for a, b in self._plan if b is not None) if tail else ()

    @classmethod
    def for_class(cls, msg_class: Any, crc: Callable[[bytes, int], int]) -> MessageCodec | None:
        try:
            return cls(msg_class, crc)
        except ValueError:
            return None

    def payload(self, msg: Any) -> bytes:
        """The packed fields of ``msg`` (untruncated), as the generated ``pack`` method packs them."""
        vals = self._get(msg)
        if not self._arrays:
            return self.unpacker.pack(*vals)
        return self._pack_arrays(vals)

    def _pack_arrays(self, vals: tuple) -> bytes:
        arrays = self._arrays
        if len(arrays) == 1:
            i, n = arrays[0]
            return self.unpacker.pack(*vals[:i], *vals[i][:n], *vals[i + 1 :])
        flat: list[Any] = []
        prev = 0
        for i, n in arrays:
            flat.extend(vals[prev:i])
            flat.extend(vals[i][:n])
            prev = i + 1
        flat.extend(vals[prev:])
        return self.unpacker.pack(*flat)  # struct.error for a short array (pymavlink: IndexError)

    def frame(self, payload: bytes, seq: int, sysid: int, compid: int) -> tuple[bytes, int]:
        """(frame bytes, CRC) of ``payload`` sent with ``seq`` from ``sysid``/``compid``."""
        p = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 truncation, as pymavlink's _pack
        body = _HEADER_V2.pack(_MAGIC_V2, len(p), 0, 0, seq, sysid, compid, self._id_lo, self._id_hi) + p
        crc = self._crc(body[1:] + self.crc_extra, 0xFFFF)
        return body + _CRC.pack(crc), crc

    def pack(self, msg: Any, seq: int, sysid: int, compid: int) -> bytes:
        """``msg`` framed as ``msg.pack(mav)`` frames it (``mav.seq`` = ``seq``), leaving ``msg`` as pymavlink's
        pack leaves it (header, payload, frame and CRC stored on the message)."""
        payload = self.unpacker.pack(*self._get(msg)) if not self._arrays else self._pack_arrays(self._get(msg))
        p = payload.rstrip(b"\x00") or payload[:1]
        mlen = len(p)
        body = _HEADER_V2.pack(_MAGIC_V2, mlen, 0, 0, seq, sysid, compid, self._id_lo, self._id_hi) + p
        crc = self._crc(body[1:] + self.crc_extra, 0xFFFF)
        buf = body + _CRC.pack(crc)
        h = msg._header
        h.mlen = mlen
        h.seq = seq
        h.srcSystem = sysid
        h.srcComponent = compid
        h.incompat_flags = h.compat_flags = 0
        msg._payload = p
        msg._msgbuf = buf
        msg._crc = crc
        return buf

    def decode(self, buf: bytes, start: int, end: int, crc: int) -> Any:
        """The message object of the checked frame ``buf[start:end]`` (what ``MAVLink.decode`` returns)."""
        mlen = buf[start + 1]
        payload = buf[start + _HEADER_V2_LEN : start + _HEADER_V2_LEN + mlen]
        size = self.size
        if mlen < size:
            payload += bytes(size - mlen)  # MAVLink 2 truncation: the dropped bytes were zeros
        elif mlen > size:
            payload = payload[:size]
        t = self.unpacker.unpack(payload)
        if self._identity:
            msg = self.cls(*t)
        elif self._scalars is not None:
            msg = self.cls(*self._scalars(t), *[list(t[sl]) for sl in self._tail_arrays])
        else:
            msg = self.cls(*[t[a] if b is None else list(t[a:b]) for a, b in self._plan])
        h = msg._header
        h.mlen = mlen
        h.seq = buf[start + 4]
        h.srcSystem = buf[start + 5]
        h.srcComponent = buf[start + 6]
        msgbuf = bytearray(buf[start:end])
        msg._msgbuf = msgbuf
        msg._payload = msgbuf[6:-2]  # sic: what pymavlink's decode stores
        msg._crc = crc
        return msg


class EndpointError(RuntimeError):
    """The endpoint cannot be opened or used; the message names the connection string and why."""


def parse_url(url: str) -> tuple[str, str, int]:
    """``scheme:host:port`` -> (scheme, host, port); raises EndpointError for anything else."""
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in _SCHEMES:
        raise EndpointError(
            f"{url!r}: expected a connection string SCHEME:HOST:PORT with SCHEME one of {', '.join(_SCHEMES)}"
        )
    scheme, host, port_s = parts
    try:
        port = int(port_s)
    except ValueError:
        raise EndpointError(f"{url!r}: port {port_s!r} is not a number") from None
    if not 0 < port < 65536:
        raise EndpointError(f"{url!r}: port {port} outside 1..65535")
    return scheme, host, port


def is_loopback(host: str) -> bool:
    """``host`` is this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def warn_if_exposed(prog: str, url: str, signed: bool) -> None:
    """A warning on stderr when ``url`` listens beyond loopback without signing: anyone on that network
    could then talk to this process (the addresses are always the user's choice: no default listens there)."""
    try:
        scheme, host, _ = parse_url(url)
    except EndpointError:
        return
    if scheme in ("udpin", "tcpin", "udp") and not is_loopback(host) and not signed:
        print(f"{prog}: warning: listening on {host} beyond loopback without MAVLink signing: anyone who can "
              f"reach it can send to this process (give --signing-key-file, or listen on 127.0.0.1)",
              file=sys.stderr, flush=True)


def _probe_bind(url: str, scheme: str, host: str, port: int) -> None:
    """pymavlink binds UDP with SO_REUSEADDR, which hides a port already in use: check first, plainly."""
    kind = socket.SOCK_STREAM if scheme == "tcpin" else socket.SOCK_DGRAM
    probe = socket.socket(socket.AF_INET, kind)
    try:
        probe.bind((host, port))
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise EndpointError(f"{url}: port {port} is already in use on {host}") from None
        raise EndpointError(f"{url}: cannot bind {host}:{port}: {exc.strerror}") from None
    finally:
        probe.close()


class Endpoint:
    """One MAVLink link. ``clock_us`` gives the tlog timestamps (default: wall clock).

    ``bookkeeping=False`` skips pymavlink's per-connection bookkeeping of received messages
    (``conn.post_message``: ``conn.messages``, its packet-loss counters, ``message_hooks``) for a caller
    that keeps its own counters, as the flight model and the companion do; it costs a few microseconds a
    message.
    """

    def __init__(
        self,
        url: str,
        source_system: int,
        source_component: int,
        tlog_path: str | os.PathLike[str] | None = None,
        clock_us: Callable[[], int] | None = None,
        connect_timeout_s: float = 5.0,
        bookkeeping: bool = True,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
    ):
        self.url = url
        self.scheme, self.host, self.port = parse_url(url)
        self.source_system = source_system
        self.source_component = source_component
        self.tlog_path = tlog_path
        self.clock_us = clock_us or (lambda: int(time.time() * 1e6))
        self.connect_timeout_s = connect_timeout_s
        self.bookkeeping = bookkeeping
        self.signing_key = signing_key
        self.signing_link_id = signing_link_id
        self.guard: Guard | None = None  # the signature checker, once started with a key
        self.conn: Any = None
        self._tlog: Any = None
        self.stats: Counter[str] = Counter()
        self.peer_closed = False  # a TCP peer closed the connection (EOF); UDP has no such state
        # Fast path (set up by start()): codecs by message id and by class, the dialect's map and CRC.
        self._fast = False
        self._codecs: dict[int, MessageCodec | None] = {}
        self._codecs_by_class: dict[type, MessageCodec | None] = {}
        self._mavlink_map: dict[int, Any] = {}
        self._crc: Callable[[bytes, int], int] | None = None
        self._rlist: list[int] = []
        self._sock: Any = None
        self._readable: Callable[[int], list] | None = None  # poll(0) of the socket

    # -- lifecycle ---------------------------------------------------------------------------------
    def start(self) -> Endpoint:
        if self.scheme in ("udpin", "tcpin"):
            _probe_bind(self.url, self.scheme, self.host, self.port)
        try:
            if self.scheme == "tcp":
                self.conn = self._connect_tcp()
            else:
                self.conn = mavutil.mavlink_connection(
                    self.url, source_system=self.source_system, source_component=self.source_component,
                    dialect="common", autoreconnect=False,
                )
        except OSError as exc:
            raise EndpointError(f"{self.url}: cannot open: {exc}") from None
        self.conn.mav.robust_parsing = True
        dialect = sys.modules[type(self.conn.mav).__module__]
        self._fast = str(getattr(dialect, "WIRE_PROTOCOL_VERSION", "")) == "2.0"
        if self.signing_key is not None:
            self.guard = enable(self.conn.mav, self.signing_key, self.signing_link_id)
            self._fast = False  # pymavlink signs and parses; our Guard checks the signatures
        self._mavlink_map = getattr(dialect, "mavlink_map", {})
        self._crc = _dialect_crc(dialect) if self._fast else None
        fd = self.conn.fd if getattr(self.conn, "fd", None) is not None else self.conn.port.fileno()
        self._rlist = [fd]
        self._sock = self.conn.port if isinstance(self.conn, mavutil.mavudp) else None
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        self._readable = poller.poll
        if self.tlog_path is not None:
            self._tlog = open(self.tlog_path, "wb")
        return self

    def _connect_tcp(self) -> Any:
        """One connect attempt at a time (mavutil's own retries sleep a second each), bounded in time.

        No probe connection first: a single-client TCP server would take the probe as its client."""
        deadline = time.monotonic() + self.connect_timeout_s
        last: OSError | None = None
        while time.monotonic() < deadline:
            try:
                conn = mavutil.mavlink_connection(
                    self.url, source_system=self.source_system, source_component=self.source_component,
                    dialect="common", autoreconnect=False, retries=1,
                )
            except OSError as exc:
                last = exc
                time.sleep(0.05)
                continue
            # pymavlink prints on a closed peer and retries on every read; note it once instead.
            conn.handle_eof = conn.handle_disconnect = self._peer_closed
            return conn
        raise EndpointError(f"{self.url}: no TCP server answered within {self.connect_timeout_s:g} s ({last})")

    def _peer_closed(self) -> None:
        if not self.peer_closed:
            self.peer_closed = True
            self.stats["peer_closed"] += 1

    def stop(self) -> None:
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
        if self.conn is not None:
            try:
                self.conn.close()
            finally:
                self.conn = None
                self._sock = None
                self._readable = None

    def __enter__(self) -> Endpoint:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def signing_summary(self) -> dict[str, Any]:
        """What the summaries report under ``signing``: the Guard's counts, or ``{"enabled": False}``."""
        return self.guard.summary() if self.guard is not None else {"enabled": False}

    @property
    def mav(self) -> Any:
        """The pymavlink ``MAVLink`` object: ``endpoint.mav.attitude_encode(...)`` builds messages."""
        return self.conn.mav

    # -- fast path -----------------------------------------------------------------------------------
    def codec(self, msg_id: int) -> MessageCodec | None:
        """The :class:`MessageCodec` of ``msg_id`` (None: not in the dialect, has char fields, or no fast path)."""
        try:
            return self._codecs[msg_id]
        except KeyError:
            cls = self._mavlink_map.get(msg_id)
            codec = MessageCodec.for_class(cls, self._crc) if cls is not None and self._crc is not None else None
            self._codecs[msg_id] = codec
            if cls is not None:
                self._codecs_by_class[cls] = codec
            return codec

    def _pack_fast(self, msg: Any, mav: Any) -> bytes | None:
        """``msg`` framed with ``mav.seq`` as ``msg.pack(mav)`` would frame it; None: leave it to pymavlink."""
        if mav.signing.sign_outgoing or mav.send_callback is not None:
            return None
        cls = type(msg)
        try:
            codec = self._codecs_by_class[cls]
        except KeyError:
            msg_id = getattr(cls, "id", None)
            codec = self.codec(msg_id) if msg_id is not None and self._mavlink_map.get(msg_id) is cls else None
            self._codecs_by_class[cls] = codec
        if codec is None:
            return None
        return codec.pack(msg, mav.seq, mav.srcSystem, mav.srcComponent)

    def _write(self, buf: bytes) -> None:
        """``conn.write(buf)``; over UDP straight to the socket, as ``mavudp.write`` does it (socket errors
        are swallowed there too: a vanished UDP peer is not an error of ours)."""
        sock = self._sock
        conn = self.conn
        if sock is None or conn.broadcast or (conn.udp_server and conn.timeout > 0 and len(conn.clients) > 1):
            conn.write(buf)
            return
        try:
            if conn.udp_server:
                for address in conn.clients:
                    sock.sendto(buf, address)
            elif conn.resolved_destination_addr == conn.destination_addr[0]:
                sock.sendto(buf, conn.destination_addr)
            else:
                conn.write(buf)  # the first send resolves the destination host once
        except OSError:
            pass

    def _parse_fast(self, data: bytes) -> list[Any] | None:
        """The messages of a datagram made only of whole, unsigned MAVLink 2 frames with good CRCs and a
        codec each; None for anything else (pymavlink's parser then handles the datagram). Called only when
        the fast path is on, so the dialect's CRC function is set."""
        out = []
        n = len(data)
        i = 0
        crc16 = self._crc
        assert crc16 is not None
        codecs = self._codecs
        while i < n:
            if data[i] != _MAGIC_V2 or i + _HEADER_V2_LEN > n or data[i + 2] or data[i + 3]:
                return None  # not v2, short, or incompat/compat flags (signing) set
            end = i + data[i + 1] + _HEADER_V2_LEN + 2
            if end > n:
                return None
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            try:
                codec = codecs[msg_id]
            except KeyError:  # an id not looked up yet
                codec = self.codec(msg_id)
            if codec is None:
                return None
            crc = crc16(data[i + 1 : end - 2] + codec.crc_extra, 0xFFFF)
            if crc != data[end - 2] | data[end - 1] << 8:
                return None
            out.append(codec.decode(data, i, end, crc))
            i = end
        return out

    # -- traffic -------------------------------------------------------------------------------------
    def fileno(self) -> int:
        """The socket's file descriptor (for ``select`` beside other descriptors)."""
        conn = self.conn
        return conn.fd if getattr(conn, "fd", None) is not None else conn.port.fileno()

    def has_peer(self) -> bool:
        """False only for a UDP server that has not heard from anyone yet (nowhere to send to)."""
        conn = self.conn
        return not (getattr(conn, "udp_server", False) and not conn.clients)

    def frame(self, msg: Any) -> bytes:
        """``msg`` framed as :meth:`send` would send it, taking the next sequence number, but not sent.

        For a caller that decides later when (or whether) the frame goes out, as a link emulator does:
        the receiver's sequence-gap loss detection then sees what was never written. Write it with
        :meth:`write_frames`. The one place besides :meth:`send` where the sequence number moves."""
        mav = self.conn.mav
        fast = self._fast and not mav.signing.sign_outgoing and mav.send_callback is None
        codec = self._codecs_by_class.get(type(msg)) if fast else None
        buf = codec.pack(msg, mav.seq, mav.srcSystem, mav.srcComponent) if codec is not None else (
            (self._pack_fast(msg, mav) if fast else None) or msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return buf

    def write_frames(self, bufs: list[bytes]) -> None:
        """Write already framed MAVLink messages (:meth:`frame`) in one write, counted and logged to the tlog
        like :meth:`send_many` (one tlog entry per frame, all with the write's time stamp)."""
        try:
            self._write(b"".join(bufs))
        except OSError as exc:
            self.stats[f"send_error_{exc.errno}"] += 1
            return
        self.stats["sent"] += len(bufs)
        tlog = self._tlog
        if tlog is not None:
            stamp = _STAMP.pack(self.clock_us())
            tlog.write(stamp + stamp.join(bufs))

    def send(self, msg: Any) -> None:
        """Pack and send ``msg`` (a pymavlink message object); log it to the tlog."""
        mav = self.conn.mav
        buf = self._pack_fast(msg, mav) if self._fast else None
        try:
            if buf is None:
                mav.send(msg)
                buf = msg.get_msgbuf()
            else:
                self._write(buf)
                mav.seq = (mav.seq + 1) % 256  # after the write, as in MAVLink.send
                mav.total_packets_sent += 1
                mav.total_bytes_sent += len(buf)
        except OSError as exc:
            # A UDP peer that is gone answers with ICMP port unreachable: count it, do not die.
            self.stats[f"send_error_{exc.errno}"] += 1
            return
        self.stats["sent"] += 1
        if self._tlog is not None:
            self._tlog.write(_STAMP.pack(self.clock_us()) + buf)

    def forward(self, msg: Any) -> None:
        """Send a received message on as it came (its sender's ids, sequence number and signature): what
        a router does. Logged to the tlog and counted as ``forwarded``."""
        buf = msg.get_msgbuf()
        try:
            self._write(bytes(buf))
        except OSError as exc:
            self.stats[f"send_error_{exc.errno}"] += 1
            return
        self.stats["forwarded"] += 1
        if self._tlog is not None:
            self._tlog.write(_STAMP.pack(self.clock_us()) + bytes(buf))

    def send_many(self, msgs: list[Any]) -> None:
        """Pack ``msgs`` and send them with one write: over UDP, one datagram holding every frame.

        A peer blocked on the socket is woken once instead of once per message, which is most of the
        cost of a loopback round trip. MAVLink parsers (pymavlink's ``recv_msg``/``parse_buffer``,
        :meth:`poll`) read several frames from one datagram. Each message is logged to the tlog.
        """
        self.write_frames([self.frame(msg) for msg in msgs])

    def poll(self, readable: bool = False, max_datagrams: int | None = None) -> list[Any]:
        """Every valid message that has arrived, in order, without blocking. Garbage is counted.

        Over UDP each datagram is parsed on its own (the parser is reset between datagrams), so a
        truncated or corrupt datagram cannot swallow the valid frames of the next one. ``readable``:
        the caller has just seen the socket readable (:meth:`wait`), so the first read need not ask.
        ``max_datagrams`` (UDP): read at most this many datagrams, for a caller that stamps each one's
        arrival time itself (the relay).
        """
        if self.scheme != "tcp" and self.scheme != "tcpin":
            return self._poll_datagrams(readable, max_datagrams)
        out: list[Any] = []
        conn = self.conn
        while not self.peer_closed:
            try:
                msg = conn.recv_msg()
            except OSError as exc:
                self.stats[f"recv_error_{exc.errno}"] += 1
                break
            except Exception as exc:  # pymavlink raises plain exceptions on some malformed frames
                self.stats["bad_data"] += 1
                self.stats[f"bad_data:{type(exc).__name__}"] += 1
                continue
            if msg is None:
                break
            self._accept(msg, out, post=False)  # recv_msg already ran post_message
        return out

    def _accept(self, msg: Any, out: list[Any], post: bool = True) -> None:
        """Count garbage; pass a valid message to pymavlink's bookkeeping, the tlog and ``out``."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA" and self.guard is not None and "signature" in str(getattr(msg, "reason", "")):
            self.stats["signing_refused"] += 1
            self.stats["signing:" + self.guard.refusal()] += 1
            return
        if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
            self.stats["bad_data"] += 1
            self.stats["bad_data:" + _reason_key(getattr(msg, "reason", "") or mtype)] += 1
            return
        if post and self.bookkeeping:
            self.conn.post_message(msg)
        self.stats["received"] += 1
        self._log(msg)
        out.append(msg)

    def _log(self, msg: Any) -> None:
        if self._tlog is not None:
            self._tlog.write(_STAMP.pack(self.clock_us()) + msg.get_msgbuf())

    def _recv_datagram(self) -> bytes:
        """One datagram, or b"" if none is waiting: ``mavudp.recv`` minus a Python call level."""
        sock = self._sock
        if sock is None:
            return self.conn.recv()
        try:
            data, addr = sock.recvfrom(_UDP_MAX)
        except OSError as exc:
            if exc.errno in _AGAIN:
                return b""
            raise
        conn = self.conn
        if conn.udp_server:  # a udpin endpoint answers every address it has heard from
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
        elif conn.broadcast:
            conn.last_address = addr
        return data

    def _poll_datagrams(self, ready: bool = False, max_datagrams: int | None = None) -> list[Any]:
        out: list[Any] = []
        left = -1 if max_datagrams is None else max_datagrams
        mav = self.conn.mav
        fast = self._fast
        stats = self.stats
        # Ask the socket before each read: poll(0) costs a third of the EAGAIN exception an empty read raises.
        readable = self._readable if self._sock is not None else None
        empty = 0
        sock = self._sock
        conn = self.conn
        while left != 0:
            if ready:
                ready = False
            elif readable is not None and not readable(0):
                break
            try:
                if sock is not None and conn.udp_server:  # _recv_datagram, inline for the udpin flight model
                    try:
                        data, addr = sock.recvfrom(_UDP_MAX)
                    except OSError as exc:
                        if exc.errno not in _AGAIN:
                            raise
                        data = b""
                    else:
                        conn.clients.add(addr)
                        conn.clients_last_alive[addr] = time.time()
                else:
                    data = self._recv_datagram()
            except OSError as exc:
                stats[f"recv_error_{exc.errno}"] += 1
                break
            if not data:
                # Nothing read although the socket was readable (an ICMP error consumed, an empty
                # datagram): ask once more, but never spin.
                empty += 1
                if readable is None or empty > 1:
                    break
                continue
            empty = 0
            left -= 1
            msgs = self._parse_fast(data) if fast else None
            if msgs is not None:
                mav.total_bytes_received += len(data)
                mav.total_packets_received += len(msgs)
                stats["received"] += len(msgs)
                if self.bookkeeping:
                    post = self.conn.post_message
                    for msg in msgs:
                        post(msg)
                tlog = self._tlog
                if tlog is not None:
                    stamp = _STAMP.pack(self.clock_us())  # one datagram, one time stamp
                    for msg in msgs:
                        tlog.write(stamp + msg._msgbuf)
                out.extend(msgs)
                continue
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = _HEADER_MIN
            mav.have_prefix_error = False
            try:
                msgs = mav.parse_buffer(data) or []
            except Exception as exc:  # pymavlink raises plain exceptions on some malformed frames
                stats["bad_data"] += 1
                stats[f"bad_data:{type(exc).__name__}"] += 1
                continue
            for msg in msgs:
                self._accept(msg, out)
            if mav.buf_len() > 0:
                stats["bad_data"] += 1
                stats["bad_data:truncated"] += 1
        return out

    def wait(self, timeout_s: float) -> bool:
        """Block until bytes are readable or ``timeout_s`` passes; True if readable.

        A TCP peer that has closed leaves the socket readable (at EOF) for ever: then this just sleeps out
        the timeout and says False, so callers time out on the silent peer instead of spinning."""
        if self.peer_closed:
            time.sleep(max(0.0, timeout_s))
            return False
        readable, _, _ = select.select(self._rlist, [], [], timeout_s if timeout_s > 0.0 else 0.0)
        return bool(readable)

    def flush_tlog(self) -> None:
        if self._tlog is not None:
            self._tlog.flush()


def _reason_key(reason: str) -> str:
    r = reason.lower()
    if "crc" in r:
        return "bad_crc"
    if "unknown" in r or "invalid mavlink" in r:
        return "unknown_id"
    if "magic" in r or "prefix" in r:
        return "bad_prefix"
    return "other"
