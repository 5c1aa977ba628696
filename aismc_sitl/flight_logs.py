"""The flight model's files and wire output helpers: ``vehicle.csv`` streamed, events, summary, tlog clock.

Everything here is bookkeeping kept off the per-step path of :mod:`aismc_sitl.flight_model`: rows are
appended to a flat array per step and written about every 20 ms of wall time; a killed run leaves whole
CSV lines and a parseable tlog.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from array import array
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_bridge.endpoint import Endpoint
from mavlink_bridge.link import LinkDirection, direction_summary
from mavlink_bridge.link_spec import DirectionSpec, LinkSpec, link_to_dict
from sitl.runner import VEHICLE_COLUMNS

__all__ = ["SERVER_COLUMNS", "AGE_COL", "UP_TYPE", "CsvColumns", "Logs", "TlogClock", "send_frames", "quantiles",
           "link_summary", "lateness_stats"]

SERVER_COLUMNS = VEHICLE_COLUMNS + ("cmd_time_s", "cmd_age_s", "stale_state", "delivered") + tuple(
    f"meas_{c}" for c in ("roll", "pitch", "yaw", "p", "q", "r")
)
AGE_COL = SERVER_COLUMNS.index("cmd_age_s")
UP_TYPE = "SET_ACTUATOR_CONTROL_TARGET"  # the one message type the up direction carries
_DOWN_TYPE = "ATTITUDE"  # the message type whose fate is the ``delivered`` column
_DATAGRAM_MAX_BYTES = 65000  # frames due at one step go out in one datagram below this size (UDP: 65507)


class CsvColumns(Mapping):
    """``ServerResult.data`` of a run with ``out_dir``: the columns of ``vehicle.csv``, read (once) when
    first asked for. The flight model keeps no rows in memory once they are written; the values read
    back are the logged ones bit for bit (the CSV holds each float's shortest round-trip ``repr``)."""

    def __init__(self, path: Path, columns: tuple[str, ...]):
        self.path = path
        self.columns = columns
        self._data: dict[str, np.ndarray] | None = None

    def _load(self) -> dict[str, np.ndarray]:
        if self._data is None:
            with warnings.catch_warnings():  # a run that logged no step: a header only, no data
                warnings.simplefilter("ignore", UserWarning)
                arr = np.loadtxt(self.path, delimiter=",", skiprows=1, ndmin=2).reshape(-1, len(self.columns))
            self._data = {c: arr[:, i] for i, c in enumerate(self.columns)}
        return self._data

    def __getitem__(self, key: str) -> np.ndarray:
        return self._load()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.columns)

    def __len__(self) -> int:
        return len(self.columns)


class TlogClock:
    """The tlog time stamp source: set per step (sim-timed modes) or the wall clock (realtime)."""

    __slots__ = ("us", "wall")

    def __init__(self) -> None:
        self.us = 0
        self.wall = True

    def __call__(self) -> int:
        return int(time.time() * 1e6) if self.wall else self.us


class Logs:
    """The files in ``out_dir``: streamed CSV rows, events, summary. All no-ops without ``out_dir``."""

    def __init__(self, out_dir: Path | None, n_cols: int):
        self.out_dir = out_dir
        self.n_cols = n_cols
        self.events: list[dict[str, Any]] = []
        self.rows_written = 0
        self._csv: Any = None
        self._events: Any = None
        self.files: dict[str, Path] = {}
        if out_dir is not None:
            self.files = {
                "vehicle_csv": out_dir / "vehicle.csv",
                "summary": out_dir / "vehicle_summary.json",
                "events": out_dir / "events.jsonl",
                "tlog": out_dir / "telemetry.tlog",
            }

    def open(self) -> None:
        """Create ``out_dir`` and open the streamed files (the Endpoint opens the tlog itself)."""
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._csv = open(self.files["vehicle_csv"], "w", encoding="ascii")
            self._csv.write(",".join(SERVER_COLUMNS) + "\n")
            self._csv.flush()  # the header on disk at once: a kill at start-up leaves a readable, empty log
            self._events = open(self.files["events"], "w", encoding="utf-8")

    @property
    def tlog_path(self) -> Path | None:
        return self.files.get("tlog")

    def event(self, t_s: float, name: str, detail: Any = None) -> None:
        entry = {"t_s": t_s, "event": name, "detail": detail}
        self.events.append(entry)
        if self._events is not None:
            self._events.write(json.dumps(entry) + "\n")

    def flush_rows(self, rows: array, ages: array) -> None:
        """Append the rows logged since the last flush (same text as ``write_timeseries``) and drop them
        from ``rows``: of a written row only its ``cmd_age_s`` stays in memory, appended to ``ages`` if
        finite (the summary's quantiles need no more). Without ``out_dir`` nothing is written and ``rows``
        keeps every row."""
        if self._csv is None:
            return
        nc = self.n_cols
        n = len(rows) // nc
        if n:
            values = rows[: n * nc].tolist()
            lines = [",".join([repr(v) for v in values[i : i + nc]]) for i in range(0, len(values), nc)]
            self._csv.write("\n".join(lines) + "\n")
            finite = math.isfinite
            ages.extend([a for a in rows[AGE_COL : n * nc : nc] if finite(a)])
            del rows[: n * nc]  # the same array object: the step loop holds its bound extend
            self.rows_written += n
        self._csv.flush()
        self._events.flush()

    def write_summary(self, summary: dict[str, Any]) -> None:
        if self.out_dir is None:
            return
        path = self.files["summary"]
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
        os.replace(tmp, path)  # a reader never sees half a summary

    def close(self) -> None:
        for fh in (self._csv, self._events):
            if fh is not None:
                fh.close()
        self._csv = self._events = None


def send_frames(ep: Endpoint, bufs: list[bytes]) -> None:
    """Write the MAVLink frames ``bufs`` in one datagram (more only above ``_DATAGRAM_MAX_BYTES``).

    The frames keep the sequence numbers they were given when offered to the link
    (:meth:`Endpoint.frame`), so the receiver's sequence-gap loss detection sees what the link lost.
    """
    if len(bufs) > 1 and sum(map(len, bufs)) > _DATAGRAM_MAX_BYTES:  # a backlog of many steps: rare
        for chunk in _datagram_chunks(bufs):
            ep.write_frames(chunk)
        return
    ep.write_frames(bufs)


def _datagram_chunks(bufs: list[bytes]) -> list[list[bytes]]:
    """``bufs`` split, in order, into runs of at most ``_DATAGRAM_MAX_BYTES`` (a larger frame alone)."""
    chunks: list[list[bytes]] = [[]]
    size = 0
    for f in bufs:
        if size + len(f) > _DATAGRAM_MAX_BYTES and chunks[-1]:
            chunks.append([])
            size = 0
        chunks[-1].append(f)
        size += len(f)
    return chunks


def quantiles(values: np.ndarray) -> dict[str, Any]:
    """n, median, p95, max (and mean) of ``values``; None each when empty."""
    if not values.size:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    med, p95 = np.percentile(values, (50, 95))
    return {"n": int(values.size), "mean": float(values.mean()), "median": float(med), "p95": float(p95),
            "max": float(values.max())}


def link_summary(link: LinkSpec, mode: str, down: LinkDirection | None, up: LinkDirection | None,
                 seeds: tuple[int, int], unsolicited: int | None, ideal_counts: tuple[int, int],
                 final: bool) -> dict[str, Any]:
    """The scenario's link per direction: ``configured`` (the DirectionSpec as data) next to
    ``observed`` for the message type that carries the loop (ATTITUDE down, SET_ACTUATOR_CONTROL_TARGET
    up: counts, loss rate, longest and mean loss run, delay median/p95/p99/max/mean; computed in the
    final summary only, None while running and when the link is not emulated), plus ``all_types``,
    the direction's counters for every message type. ``seeds``: (up, down); ``unsolicited``: emulated
    lockstep's commands that reached the socket while none was awaited (0 unless a lockstep timeout
    happened; otherwise the run would not be reproducible from its seed), else None; ``ideal_counts``:
    the messages an ideal link in sim time carried (steps down, commands up)."""
    out: dict[str, Any] = {
        "mode": mode,
        "emulated": down is not None,
        "ideal": link.is_ideal,
        "preset": link.preset,
        "seeds": {"up": seeds[0], "down": seeds[1]},
        "unsolicited_answers": unsolicited,
    }
    if mode == "none" and not link.is_ideal:
        out["note"] = ("realtime: the flight model does not emulate the link; run aismc-sitl relay between the "
                       "two processes (the launcher does)")
    for name, spec, direction, msg_type, n in (("down", link.down, down, _DOWN_TYPE, ideal_counts[0]),
                                               ("up", link.up, up, UP_TYPE, ideal_counts[1])):
        entry: dict[str, Any] = {"msg_type": msg_type, "configured": link_to_dict(spec),
                                 "observed": None}
        if final and mode == "sim_time":
            entry["observed"] = _observed(spec, direction, msg_type, n)
            if direction is not None:
                entry["all_types"] = direction.stats
        out[name] = entry
    return out


def _observed(spec: DirectionSpec, direction: LinkDirection | None, msg_type: str, n: int) -> dict[str, Any]:
    if direction is not None:
        return direction_summary(direction, spec, msg_type)["observed"]
    # Ideal link in sim time: every message delivered once, at the sim time it was offered.
    obs: dict[str, Any] = {key: 0 for key in ("offered", "delivered", "lost_random", "lost_burst", "lost_outage",
                                              "dropped_queue", "duplicated", "reordered", "lost", "in_flight")}
    obs.update(offered=n, delivered=n, loss_rate=0.0 if n else None, longest_burst=0, mean_burst=None,
               delay_s=dict.fromkeys(("median", "p95", "p99", "max", "mean"), 0.0) if n else None)
    return obs


def lateness_stats(lateness_s: array, overruns: int) -> dict[str, Any]:
    """Release lateness of the realtime steps (wall time after their due time), s."""
    late = np.array(lateness_s)
    stats: dict[str, Any] = {"overruns": overruns}
    if late.size:
        stats.update(lateness_p50_s=float(np.percentile(late, 50)), lateness_p99_s=float(np.percentile(late, 99)),
                     lateness_max_s=float(late.max()))
    return stats
