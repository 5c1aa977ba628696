"""Cost of the emulated link's ideal path: one ``submit`` plus one ``pop_due`` per message, in microseconds.

The ideal direction is a pass-through; this measures what it costs per message with the per-message
record on (the default) and off, best of ``--repeats`` runs of ``--n`` messages each. (It was a test that
asserted nothing, tests/test_link.py; it is a figure, so it lives here.)

    .venv/bin/python benchmarks/bench_link.py [--n 200000] [--repeats 5]

This is a benchmark, not a test: nothing under ``tests/`` imports it.
"""

from __future__ import annotations

import argparse
import time

from mavlink_bridge.link import DirectionSpec, LinkDirection


def pass_through_us(n: int, record: bool) -> float:
    """Wall time per message (us) of ``n`` submit + pop_due pairs on an ideal direction."""
    link = LinkDirection(DirectionSpec(), 0, record=record)
    data = bytes(40)
    start = time.perf_counter()
    for k in range(n):
        t = k * 0.01
        link.submit(t, data, "ATTITUDE")
        link.pop_due(t)
    cost = (time.perf_counter() - start) / n * 1e6
    if link.stats["delivered"] != n:
        raise RuntimeError(f"delivered {link.stats['delivered']} of {n}")
    return cost


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--n", type=int, default=200_000, help="messages per run")
    p.add_argument("--repeats", type=int, default=5, help="runs per setting (the best is reported)")
    a = p.parse_args(argv)
    for record in (True, False):
        best = min(pass_through_us(a.n, record) for _ in range(a.repeats))
        print(f"ideal pass-through, record {'on ' if record else 'off'}: submit + pop_due = {best:.2f} us per message")


if __name__ == "__main__":
    main()
