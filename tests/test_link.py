"""Acceptance tests for mavlink_bridge.link: each impairment model against its definition.

Statistical checks use fixed seeds (so they are deterministic) and the test an independent oracle gives:
scipy.stats distributions for the jitter (KS at alpha 0.01, N >= 5000), the 99.9 % binomial interval for
Bernoulli counts, the Markov-chain variance for the Gilbert-Elliott rate. Timing models (latency, the
serial line, outages, the queue) are checked to the microsecond against values computed here by hand.
"""

from __future__ import annotations

import dataclasses
import json
import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from mavlink_bridge.frozen import FrozenDict
from mavlink_bridge import link as link_module
from mavlink_bridge.link import LINK_STREAMS, STAT_KEYS, direction_summary

from mavlink_bridge.link_spec import (
    PRESETS,
    DirectionSpec,
    JitterSpec,
    LinkSpec,
    LossSpec,
    Outage,
    link_preset,
)


def LinkDirection(spec, seed, **kw):  # noqa: N802 - the class, on the down stream unless told
    """A :class:`mavlink_bridge.link.LinkDirection` on the down stream (the tests of one direction)."""
    return link_module.LinkDirection(spec, seed, stream=kw.pop("stream", LINK_STREAMS["down"]), **kw)

US = 1_000_000


def offer(spec: DirectionSpec, n: int, *, dt: float = 0.01, size: int = 40, msg_type: str = "ATTITUDE",
          seed: int = 1) -> LinkDirection:
    """A direction fed ``n`` messages of ``size`` bytes, one every ``dt`` s from t = 0 (nothing popped)."""
    link = LinkDirection(spec, seed)
    for k in range(n):
        link.submit(k * dt, bytes(size), msg_type)
    return link


def drain(link: LinkDirection) -> list[tuple[float, bytes]]:
    """Pop everything in flight, returning ``(delivery time, data)`` in delivery order."""
    out = []
    while (t := link.next_due_s()) is not None:
        out.extend((t, data) for data in link.pop_due(t))
    return out


def binomial_interval(n: int, p: float, confidence: float = 0.999) -> tuple[float, float]:
    tail = (1.0 - confidence) / 2.0
    return stats.binom.ppf(tail, n, p), stats.binom.ppf(1.0 - tail, n, p)


# --------------------------------------------------------------------------------------------------
# Fixed latency


@pytest.mark.parametrize("latency_s", [0.0, 1e-6, 0.001, 0.0123456, 0.25])
def test_fixed_latency_delays_every_message_by_exactly_latency(latency_s: float) -> None:
    link = offer(DirectionSpec(latency_s=latency_s), 2000, dt=0.0037)
    expected = round(latency_s * US) / US
    assert set(link.delays_s()) == {expected}
    assert link.stats["lost"] == 0


def test_fixed_latency_message_is_due_at_its_microsecond_and_not_before() -> None:
    link = LinkDirection(DirectionSpec(latency_s=0.0123456), seed=0)
    link.submit(1.0, b"a", "ATTITUDE")
    assert link.next_due_s() == 1.012346
    assert link.pop_due(1.012345) == []
    assert link.pop_due(1.012346) == [b"a"]
    assert link.next_due_s() is None


# --------------------------------------------------------------------------------------------------
# Jitter distributions

JITTERS = [
    pytest.param(JitterSpec("uniform", width_s=0.005), stats.uniform(loc=0.0, scale=0.005), id="uniform"),
    pytest.param(
        JitterSpec("truncated_normal", mean_s=0.002, std_s=0.003),
        stats.truncnorm(a=-0.002 / 0.003, b=np.inf, loc=0.002, scale=0.003),
        id="truncnorm",
    ),
    pytest.param(  # mean below the bound: the sampler's upper-tail branch
        JitterSpec("truncated_normal", mean_s=-0.004, std_s=0.002),
        stats.truncnorm(a=2.0, b=np.inf, loc=-0.004, scale=0.002),
        id="truncnorm-tail",
    ),
    pytest.param(JitterSpec("pareto", scale_s=0.002, shape=3.0), stats.lomax(c=3.0, scale=0.002), id="lomax"),
    pytest.param(  # the wifi preset's: infinite mean
        JitterSpec("pareto", scale_s=0.00067, shape=0.9), stats.lomax(c=0.9, scale=0.00067), id="lomax-heavy"
    ),
]


@pytest.mark.parametrize(("jitter", "dist"), JITTERS)
def test_jitter_matches_its_distribution(jitter: JitterSpec, dist: stats.rv_continuous) -> None:
    """KS test of latency-removed delays (N = 6000, alpha = 0.01), then centre and spread."""
    n, latency = 6000, 0.010
    link = offer(DirectionSpec(latency_s=latency, jitter=jitter), n, seed=20240601)
    extra = np.array(link.delays_s()) - latency
    assert len(extra) == n and extra.min() >= -1e-12
    result = stats.kstest(extra, dist.cdf)
    assert result.pvalue > 0.01, f"KS rejects: D = {result.statistic:.4f}, p = {result.pvalue:.3g}"
    # Centre: the median within 4 standard errors of the sample median (asymptotic: 1 / (2 f(m) sqrt(n))).
    median = dist.ppf(0.5)
    se_median = 1.0 / (2.0 * dist.pdf(median) * math.sqrt(n))
    assert abs(np.median(extra) - median) < 4.0 * se_median
    # Mean where the variance is finite, within 4 standard errors; spread as the interquartile range.
    if np.isfinite(dist.var()):
        assert abs(extra.mean() - dist.mean()) < 4.0 * dist.std() / math.sqrt(n)
    iqr = dist.ppf(0.75) - dist.ppf(0.25)
    assert np.subtract(*np.percentile(extra, [75, 25])) == pytest.approx(iqr, rel=0.08)


@pytest.mark.parametrize(("jitter", "dist"), JITTERS)
def test_jitter_spec_mean_and_quantiles_are_the_distributions(jitter: JitterSpec, dist: stats.rv_continuous) -> None:
    if np.isfinite(dist.mean()):
        assert jitter.expected_extra_s == pytest.approx(dist.mean(), rel=1e-9)
    else:
        assert jitter.expected_extra_s == math.inf
    for q in (0.1, 0.5, 0.95, 0.99):
        assert jitter.quantile_s(q) == pytest.approx(dist.ppf(q), rel=1e-7, abs=1e-12)


def test_jitter_of_zero_width_or_scale_is_no_jitter() -> None:
    for jitter in (JitterSpec(), JitterSpec("uniform", width_s=0.0), JitterSpec("pareto", scale_s=0.0)):
        assert jitter.is_none
        assert DirectionSpec(jitter=jitter).is_ideal


# --------------------------------------------------------------------------------------------------
# Loss


@pytest.mark.parametrize("rate", [0.01, 0.1, 0.3])
def test_bernoulli_loss_count_is_within_the_binomial_interval(rate: float) -> None:
    n = 20000
    link = offer(DirectionSpec(loss=LossSpec("bernoulli", rate=rate)), n, seed=7)
    lost = link.stats["lost_random"]
    low, high = binomial_interval(n, rate)
    assert low <= lost <= high, f"{lost} lost of {n}, 99.9 % interval [{low}, {high}]"
    assert sum(d is None for _, d in link.fates()) == lost == link.stats["lost"]
    assert link.stats["lost_burst"] == 0


@pytest.mark.parametrize(("rate", "mean_burst"), [(0.05, 4.0), (0.2, 2.0), (0.01, 10.0)])
def test_gilbert_elliott_mean_burst_and_rate(rate: float, mean_burst: float) -> None:
    """Mean burst within 10 % of configured; rate within the 99.9 % interval of a two-state chain."""
    n = 200_000
    loss = LossSpec("gilbert_elliott", rate=rate, mean_burst=mean_burst)
    link = offer(DirectionSpec(loss=loss), n, dt=0.001, seed=11)
    runs = link.loss_runs()
    lost = sum(runs)
    assert link.stats["lost_burst"] == lost and link.stats["lost_random"] == 0
    assert np.mean(runs) == pytest.approx(mean_burst, rel=0.10)
    # Var(mean of n chain states) ~ r (1 - r) / n * (1 + lam) / (1 - lam), lam = 1 - P(B->G) - P(G->B).
    lam = 1.0 - loss.p_bad_to_good - loss.p_good_to_bad
    sigma = math.sqrt(rate * (1.0 - rate) / n * (1.0 + lam) / (1.0 - lam))
    assert abs(lost / n - rate) < stats.norm.ppf(0.9995) * sigma
    # Bursts are geometric: P(length 1) = P(B->G).
    assert np.mean(np.array(runs) == 1) == pytest.approx(loss.p_bad_to_good, abs=4 * math.sqrt(0.25 / len(runs)))


def test_gilbert_elliott_transition_probabilities() -> None:
    loss = LossSpec("gilbert_elliott", rate=0.05, mean_burst=4.0)
    assert loss.p_bad_to_good == 0.25
    assert loss.p_good_to_bad == pytest.approx(0.05 / 0.95 * 0.25)
    stationary_bad = loss.p_good_to_bad / (loss.p_good_to_bad + loss.p_bad_to_good)
    assert stationary_bad == pytest.approx(0.05)


# --------------------------------------------------------------------------------------------------
# Serial line and queue


def serial_end_us(t0_us: int, cumulative_bytes: int, baud: float) -> int:
    """When the last bit of ``cumulative_bytes`` (8N1) sent from ``t0_us`` leaves the line: exact ceiling."""
    return t0_us + math.ceil(Fraction(10 * US * cumulative_bytes) / Fraction(baud))


@pytest.mark.parametrize("baud", [57600.0, 921600.0, 1234.5])
def test_serial_burst_queueing_delay_is_exact(baud: float) -> None:
    sizes = [17, 40, 255, 1, 63, 44, 280]
    latency_s = 0.002
    link = LinkDirection(DirectionSpec(latency_s=latency_s, baud=baud), seed=0)
    for i, size in enumerate(sizes):
        link.submit(1.0, bytes([i]) * size, "ATTITUDE")
    expected = [
        serial_end_us(US, sum(sizes[: i + 1]), baud) + round(latency_s * US) for i in range(len(sizes))
    ]
    assert link.delays_s() == [(e - US) / US for e in expected]
    assert [t for t, _ in drain(link)] == [e / US for e in expected]
    # The same within a microsecond by the float formula n * 10 / baud.
    float_end = [1.0 + latency_s + 10.0 * sum(sizes[: i + 1]) / baud for i in range(len(sizes))]
    np.testing.assert_allclose([e / US for e in expected], float_end, atol=1e-6)


def test_serial_line_busy_period_and_idle_restart() -> None:
    link = LinkDirection(DirectionSpec(baud=9600.0), seed=0)
    link.submit(0.0, bytes(100), "A")  # busy period from 0: ends ceil(104166.67) = 104167 us
    link.submit(0.05, bytes(50), "A")  # offered mid-transmission: waits, ends at ceil(150 bytes) = 156250 us
    link.submit(0.2, bytes(10), "A")  # line idle again: a new busy period from 0.2 s
    assert [d for _, d in link.fates()] == [0.104167, 0.15625, 0.210417]


def test_serial_queue_overflow_drops_beyond_queue_limit() -> None:
    # 48 bytes at 9600 baud = 50 ms a message. One goes on the line, queue_limit = 3 wait, the rest drop.
    link = LinkDirection(DirectionSpec(baud=9600.0, queue_limit=3), seed=0)
    for i in range(10):
        link.submit(0.0, bytes([i]) * 48, "ATTITUDE")
    assert link.stats["dropped_queue"] == 6
    assert [d for _, d in link.fates()] == [0.05, 0.1, 0.15, 0.2] + [None] * 6
    # At 0.1 s the third message starts; only the fourth waits: two places are free.
    for i in range(3):
        link.submit(0.1, bytes([10 + i]) * 48, "ATTITUDE")
    assert [d for _, d in link.fates()[10:]] == [0.25, 0.3, None]
    assert link.stats["dropped_queue"] == 7
    assert [data[0] for _, data in drain(link)] == [0, 1, 2, 3, 10, 11]


def test_serial_line_is_shared_by_message_types() -> None:
    spec = DirectionSpec(baud=9600.0).with_message("ATTITUDE_QUATERNION", loss=LossSpec("bernoulli", rate=0.0))
    link = LinkDirection(spec, seed=0)
    link.submit(0.0, bytes(48), "ATTITUDE")
    link.submit(0.0, bytes(48), "ATTITUDE_QUATERNION")
    assert [d for _, d in link.fates()] == [0.05, 0.1]


# --------------------------------------------------------------------------------------------------
# Outages


def test_outage_drops_exactly_the_messages_offered_in_the_window() -> None:
    spec = DirectionSpec(outages=(Outage(0.5, 0.75), Outage(1.2, 1.21)))
    link = offer(spec, 200)
    lost = {k for k, (_, d) in enumerate(link.fates()) if d is None}
    assert lost == set(range(50, 75)) | {120}  # t = 0.50 in, t = 0.75 out; [1.20, 1.21) holds t = 1.20
    assert link.stats["lost_outage"] == 26 == link.stats["lost"]
    assert link.loss_runs() == [25, 1]


def test_outage_does_not_shift_the_random_stream() -> None:
    """Draws happen for every offered message, so fates outside the outage are those of a run without it."""
    noisy = DirectionSpec(latency_s=0.01, jitter=JitterSpec("uniform", width_s=0.004),
                          loss=LossSpec("gilbert_elliott", rate=0.1, mean_burst=3.0))
    with_outage = dataclasses.replace(noisy, outages=(Outage(2.0, 3.0),))
    plain, cut = offer(noisy, 1000, seed=5).fates(), offer(with_outage, 1000, seed=5).fates()
    for k, (a, b) in enumerate(zip(plain, cut)):
        if 200 <= k < 300:
            assert b[1] is None
        else:
            assert a == b


# --------------------------------------------------------------------------------------------------
# Duplication, reordering, in-order delivery


def test_duplication_count_and_each_copy_has_its_own_delay() -> None:
    n, p = 20000, 0.2
    spec = DirectionSpec(latency_s=0.01, jitter=JitterSpec("uniform", width_s=0.005), duplicate_p=p)
    link = LinkDirection(spec, seed=3)
    for k in range(n):
        link.submit(k * 0.01, k.to_bytes(4, "little"), "ATTITUDE")
    dup = link.stats["duplicated"]
    low, high = binomial_interval(n, p)
    assert low <= dup <= high
    delivered = drain(link)
    assert len(delivered) == n + dup == link.stats["delivered"]
    times: dict[int, list[float]] = {}
    for t, data in delivered:
        times.setdefault(int.from_bytes(data, "little"), []).append(t)
    pairs = [ts for ts in times.values() if len(ts) == 2]
    assert len(pairs) == dup and all(len(ts) in (1, 2) for ts in times.values())
    # Own jitter draw: the two copies almost never share a microsecond (P ~ 1/5000 a pair).
    assert sum(a == b for a, b in pairs) < 0.01 * dup
    # fates() gives the first copy.
    first = {k: min(ts) for k, ts in times.items()}
    assert [d for _, d in link.fates()] == [first[k] for k in range(n)]


def test_reorder_count_hold_and_overtaking() -> None:
    n, p = 20000, 0.1
    spec = DirectionSpec(latency_s=0.005, reorder_p=p, reorder_delay_s=0.05)
    link = LinkDirection(spec, seed=9)
    for k in range(n):
        link.submit(k * 0.01, k.to_bytes(4, "little"), "ATTITUDE")
    held = link.stats["reordered"]
    low, high = binomial_interval(n, p)
    assert low <= held <= high
    delays = link.delays_s()
    assert set(delays) == {0.005, 0.055} and delays.count(0.055) == held
    order = [int.from_bytes(data, "little") for _, data in drain(link)]
    overtaken = sum(1 for i, k in enumerate(order) if any(j < k for j in order[i + 1 :i + 8]))
    assert overtaken > 0 and order != sorted(order)
    assert sorted(order) == list(range(n))


@pytest.mark.parametrize("in_order", [True, False])
def test_in_order_delivery_never_overtakes(in_order: bool) -> None:
    spec = DirectionSpec(latency_s=0.01, jitter=JitterSpec("uniform", width_s=0.05), in_order=in_order)
    link = LinkDirection(spec, seed=4)
    for k in range(5000):
        link.submit(k * 0.01, k.to_bytes(4, "little"), "ATTITUDE")
    order = [int.from_bytes(data, "little") for _, data in drain(link)]
    assert (order == list(range(5000))) is in_order
    assert min(link.delays_s()) >= 0.01


def test_in_order_with_reorder_holds_only_the_reordered_message() -> None:
    spec = DirectionSpec(latency_s=0.01, reorder_p=1.0, reorder_delay_s=0.1, in_order=True)
    link = offer(spec, 20)
    assert set(link.delays_s()) == {0.11}  # a held message does not hold back the in-order clock


# --------------------------------------------------------------------------------------------------
# Per-message specs


def test_per_message_spec_applies_to_its_type_only() -> None:
    spec = DirectionSpec(latency_s=0.02).with_message("ATTITUDE_QUATERNION", loss=LossSpec("bernoulli", rate=0.5))
    assert spec.per_message["ATTITUDE_QUATERNION"].latency_s == 0.02  # inherited
    assert isinstance(spec.per_message, FrozenDict)
    link = LinkDirection(spec, seed=2)
    n = 10000
    for k in range(n):
        link.submit(k * 0.01, b"a", "ATTITUDE")
        link.submit(k * 0.01, b"q", "ATTITUDE_QUATERNION")
    by_type = link.stats["by_type"]
    assert by_type["ATTITUDE"]["lost"] == 0
    low, high = binomial_interval(n, 0.5)
    assert low <= by_type["ATTITUDE_QUATERNION"]["lost_random"] <= high
    assert set(link.delays_s("ATTITUDE")) == set(link.delays_s("ATTITUDE_QUATERNION")) == {0.02}
    assert link.stats["offered"] == 2 * n


def test_per_message_entry_cannot_have_its_own_serial_line() -> None:
    with pytest.raises(ValueError, match=r"^per_message\['ATTITUDE'\] has baud"):
        DirectionSpec(baud=57600.0, per_message={"ATTITUDE": DirectionSpec()})
    with pytest.raises(ValueError, match="cannot nest"):
        inner = DirectionSpec().with_message("A", latency_s=0.1)
        DirectionSpec(per_message={"B": inner})


# --------------------------------------------------------------------------------------------------
# Determinism


def full_spec() -> DirectionSpec:
    """Every impairment at once."""
    base = DirectionSpec(
        latency_s=0.01,
        jitter=JitterSpec("truncated_normal", mean_s=0.002, std_s=0.004),
        loss=LossSpec("gilbert_elliott", rate=0.05, mean_burst=3.0),
        duplicate_p=0.05,
        reorder_p=0.05,
        reorder_delay_s=0.03,
        baud=115200.0,
        queue_limit=8,
        outages=(Outage(1.0, 1.3),),
    )
    return base.with_message("ATTITUDE_QUATERNION", loss=LossSpec("bernoulli", rate=0.2), in_order=True)


def feed(link: LinkDirection, n: int, pop_every_step: bool) -> list[tuple[float, bytes]]:
    delivered = []
    for k in range(n):
        t = k * 0.01
        link.submit(t, k.to_bytes(4, "little") + bytes(30), "ATTITUDE")
        link.submit(t, k.to_bytes(4, "little") + bytes(40), "ATTITUDE_QUATERNION")
        if pop_every_step:
            delivered.extend((t, d) for d in link.pop_due(t))
    return delivered


def test_same_seed_gives_identical_fates_and_deliveries() -> None:
    a, b = LinkDirection(full_spec(), 123), LinkDirection(full_spec(), 123)
    feed(a, 500, False), feed(b, 500, False)
    assert a.fates() == b.fates() and a.stats == b.stats
    assert drain(a) == drain(b)


def test_different_seed_gives_different_fates() -> None:
    a, b = LinkDirection(full_spec(), 123), LinkDirection(full_spec(), 124)
    feed(a, 500, False), feed(b, 500, False)
    assert a.fates() != b.fates()


def test_fates_do_not_depend_on_when_pop_due_is_called() -> None:
    a, b = LinkDirection(full_spec(), 77), LinkDirection(full_spec(), 77)
    early = feed(a, 500, True)
    feed(b, 500, False)
    assert a.fates() == b.fates()
    late = drain(b)
    rest = drain(a)
    # Same copies in the same order; a popped at step times, so its times are the step at or after delivery.
    assert [d for _, d in early + rest] == [d for _, d in late]


@pytest.mark.parametrize("spec", [full_spec(), DirectionSpec()], ids=["impaired", "ideal"])
def test_submit_returns_the_fate_it_records(spec: DirectionSpec) -> None:
    link = LinkDirection(spec, 5)
    returned = [link.submit(k * 0.01, bytes(40), "ATTITUDE") for k in range(500)]
    assert returned == [deliver for _, deliver in link.fates()]
    if not spec.is_ideal:
        assert None in returned  # some were lost


def test_submit_times_must_not_decrease() -> None:
    link = LinkDirection(DirectionSpec(latency_s=0.01), 0)
    link.submit(1.0, b"a", "A")
    with pytest.raises(ValueError, match="must not decrease"):
        link.submit(0.5, b"b", "A")


# --------------------------------------------------------------------------------------------------
# Invariants over arbitrary offered sequences

_SPECS = [
    DirectionSpec(),
    DirectionSpec(latency_s=0.003, jitter=JitterSpec("pareto", scale_s=0.001, shape=1.5), in_order=True),
    full_spec(),
    DirectionSpec(baud=9600.0, queue_limit=2, loss=LossSpec("bernoulli", rate=0.3), duplicate_p=0.5),
]


@settings(max_examples=60, deadline=None)
@given(
    spec_index=st.integers(0, len(_SPECS) - 1),
    seed=st.integers(0, 2**32),
    steps=st.lists(
        st.tuples(st.integers(0, 20_000), st.integers(1, 300), st.sampled_from(["ATTITUDE", "ATTITUDE_QUATERNION"])),
        max_size=80,
    ),
)
def test_invariants(spec_index: int, seed: int, steps: list[tuple[int, int, str]]) -> None:
    spec = _SPECS[spec_index]
    link = LinkDirection(spec, seed)
    t_us, popped = 0, []
    for gap_us, size, msg_type in steps:
        t_us += gap_us
        link.submit(t_us / US, bytes(size), msg_type)
        popped.extend((t_us, d) for d in link.pop_due(t_us / US))
    fates = link.fates()
    s = link.stats
    assert s["offered"] == len(steps) == len(fates)
    not_lost = sum(d is not None for _, d in fates)
    assert s["lost"] == len(steps) - not_lost
    rest = drain(link)
    assert s["duplicated"] + not_lost == len(popped) + len(rest) == link.stats["delivered"]
    assert all(d is None or d - t >= spec.latency_s - 1e-9 for t, d in fates)
    assert [t for t, _ in rest] == sorted(t for t, _ in rest)
    assert link.next_due_s() is None and link.stats["in_flight"] == 0


# --------------------------------------------------------------------------------------------------
# Ideal pass-through


def test_ideal_direction_is_a_pass_through() -> None:
    link = LinkDirection(DirectionSpec(), 0)
    assert link.is_ideal
    link.submit(0.5, b"a", "ATTITUDE")
    link.submit(0.5, b"b", "HEARTBEAT")
    assert link.next_due_s() == 0.5
    assert link.pop_due(0.4999) == []
    assert link.pop_due(0.5) == [b"a", b"b"]
    assert link.pop_due(0.5) == [] and link.next_due_s() is None
    assert link.stats["delivered"] == 2 and link.delays_s() == [0.0, 0.0]


def test_record_off_keeps_counters_only() -> None:
    link = offer(DirectionSpec(loss=LossSpec("bernoulli", rate=0.5)), 100)
    quiet = LinkDirection(DirectionSpec(loss=LossSpec("bernoulli", rate=0.5)), 1, record=False)
    for k in range(100):
        quiet.submit(k * 0.01, bytes(40), "ATTITUDE")
    assert quiet.stats == link.stats
    with pytest.raises(RuntimeError, match="record=False"):
        quiet.fates()


# --------------------------------------------------------------------------------------------------
# Summary


def test_direction_summary_configured_vs_observed() -> None:
    spec = DirectionSpec(latency_s=0.02, loss=LossSpec("gilbert_elliott", rate=0.1, mean_burst=4.0))
    link = LinkDirection(spec, 5)
    for k in range(5000):
        link.submit(k * 0.01, bytes(40), "ATTITUDE")
        link.submit(k * 0.01, bytes(12), "HEARTBEAT")
    summary = direction_summary(link, spec, "ATTITUDE")
    json.dumps(summary, allow_nan=False)
    configured, observed = summary["configured"], summary["observed"]
    assert configured["delay_s"] == {"median": 0.02, "p95": 0.02, "p99": 0.02}
    assert configured["loss_rate"] == 0.1 and configured["mean_burst"] == 4.0
    assert observed["offered"] == 5000
    assert observed["delay_s"]["median"] == observed["delay_s"]["max"] == 0.02
    assert observed["loss_rate"] == pytest.approx(0.1, abs=0.03)
    assert observed["longest_burst"] == max(link.loss_runs("ATTITUDE"))
    whole = direction_summary(link, spec, None)
    assert whole["observed"]["offered"] == 10000


@settings(max_examples=40, deadline=None)
@given(
    spec_index=st.integers(0, len(_SPECS) - 1),
    seed=st.integers(0, 2**32),
    n=st.integers(0, 400),
    folds=st.lists(st.integers(0, 400), max_size=6),
)
def test_fold_record_keeps_the_summary_exact(spec_index: int, seed: int, n: int, folds: list[int]) -> None:
    """A direction whose record is folded now and then (the flight model's long runs) summarises exactly
    as one that kept every message's record: delays, loss runs (also across a fold), counts."""
    spec = _SPECS[spec_index]
    kept, folded = LinkDirection(spec, seed), LinkDirection(spec, seed)
    at = set(folds)
    for link in (kept, folded):
        for k in range(n):
            if link is folded and k in at:
                folded.fold_record()
            t = k * 0.004
            link.submit(t, bytes(30), "ATTITUDE")
            link.submit(t, bytes(40), "ATTITUDE_QUATERNION")
            if k % 7 == 0:
                link.submit(t, bytes(12), "HEARTBEAT")
    if n in at:
        folded.fold_record()
    for msg_type in ("ATTITUDE", "ATTITUDE_QUATERNION", "HEARTBEAT", "SYSTEM_TIME", None):
        a, b = direction_summary(kept, spec, msg_type), direction_summary(folded, spec, msg_type)
        assert json.dumps(a) == json.dumps(b), msg_type  # bit for bit (floats by repr)
        # ... and both are what the per-message record says, computed the plain way.
        runs = kept.loss_runs(msg_type)
        assert folded.sorted_delays_s(msg_type) == sorted(kept.delays_s(msg_type))
        assert b["observed"]["longest_burst"] == max(runs, default=0)
        assert b["observed"]["mean_burst"] == (sum(runs) / len(runs) if runs else None)
    if at & set(range(n + 1)):
        with pytest.raises(RuntimeError, match="folded"):
            folded.fates()
        assert folded.recorded <= kept.recorded


def test_fold_record_joins_a_loss_run_across_folds() -> None:
    spec = DirectionSpec(loss=LossSpec("bernoulli", rate=0.5))
    kept, folded = LinkDirection(spec, 3), LinkDirection(spec, 3)
    for k in range(2000):
        for link in (kept, folded):
            link.submit(k * 0.01, bytes(40), "ATTITUDE")
        folded.fold_record()  # after every message: every run spans folds
    runs = kept.loss_runs("ATTITUDE")
    observed = direction_summary(folded, spec, "ATTITUDE")["observed"]
    assert max(runs) >= 5 and observed["longest_burst"] == max(runs)
    assert observed["mean_burst"] == sum(runs) / len(runs)
    assert folded.recorded == 0


def test_direction_summary_of_an_unknown_type_is_empty() -> None:
    link = offer(DirectionSpec(), 10)
    summary = direction_summary(link, DirectionSpec(), "GPS_RAW_INT")
    assert summary["observed"]["offered"] == 0 and summary["observed"]["delay_s"] is None


# --------------------------------------------------------------------------------------------------
# Presets


def test_presets_exist_and_are_valid() -> None:
    assert {"ideal", "usb-serial-921600", "telemetry-radio-57600", "wifi", "cellular-lte"} <= set(PRESETS)
    for name, spec in PRESETS.items():
        assert isinstance(spec, LinkSpec) and spec.preset == name
        hash(spec)
    assert PRESETS["ideal"].is_ideal and LinkSpec().is_ideal
    assert PRESETS["telemetry-radio-57600"].down.baud == 57600.0
    assert PRESETS["usb-serial-921600"].up.baud == 921600.0
    with pytest.raises(ValueError, match="unknown link preset 'x'"):
        link_preset("x")


def round_trip_s(spec: LinkSpec, n: int, seed: int) -> np.ndarray:
    """Delay of up plus delay of down for n independent messages (no queueing: 1 s apart)."""
    up, down = offer(spec.up, n, dt=1.0, seed=seed), offer(spec.down, n, dt=1.0, seed=seed + 1)
    return np.array(up.delays_s()) + np.array(down.delays_s())


def test_wifi_preset_reproduces_its_source_percentiles() -> None:
    """docs/link-models.md: WiFi-hop round trip about 3 ms typical, p90 about 20 ms, p99 about 250 ms."""
    spec = dataclasses.replace(
        PRESETS["wifi"], up=dataclasses.replace(PRESETS["wifi"].up, loss=LossSpec()),
        down=dataclasses.replace(PRESETS["wifi"].down, loss=LossSpec()),
    )
    rtt = round_trip_s(spec, 40000, seed=1)
    np.testing.assert_allclose(np.percentile(rtt, [50, 90, 99]), [0.003, 0.020, 0.250], rtol=0.15)


def test_lte_preset_round_trip_matches_the_reported_figures() -> None:
    """docs/link-models.md: LTE round trip about 40 ms minimum, about 49 ms average."""
    spec = PRESETS["cellular-lte"]
    no_loss = LinkSpec(dataclasses.replace(spec.up, loss=LossSpec()), dataclasses.replace(spec.down, loss=LossSpec()))
    rtt = round_trip_s(no_loss, 20000, seed=2)
    assert rtt.min() >= 0.040
    assert rtt.mean() == pytest.approx(0.050, abs=0.002)


def test_telemetry_radio_preset_carries_at_most_the_serial_rate() -> None:
    """Offered 8400 B/s (the 100 Hz ATTITUDE + ATTITUDE_QUATERNION stream) into a 5760 B/s line."""
    link = LinkDirection(PRESETS["telemetry-radio-57600"].down, 1)
    for k in range(3000):
        link.submit(k * 0.01, bytes(40), "ATTITUDE")
        link.submit(k * 0.01, bytes(44), "ATTITUDE_QUATERNION")
    by_type = link.stats["by_type"]
    assert link.stats["dropped_queue"] > 0
    # Everything not dropped at the queue went over the line (random loss happens after it).
    sent_bytes = sum((by_type[t]["offered"] - by_type[t]["dropped_queue"]) * size
                     for t, size in (("ATTITUDE", 40), ("ATTITUDE_QUATERNION", 44)))
    assert sent_bytes / 30.0 == pytest.approx(5760.0, rel=0.02)


# --------------------------------------------------------------------------------------------------
# Validation: every bad value raises ValueError naming the field


BAD = [
    (JitterSpec, {"kind": "gaussian"}, "kind"),
    (JitterSpec, {"kind": "uniform", "width_s": -0.1}, "width_s"),
    (JitterSpec, {"kind": "uniform", "width_s": float("nan")}, "width_s"),
    (JitterSpec, {"kind": "uniform", "std_s": 0.1}, "std_s"),
    (JitterSpec, {"kind": "truncated_normal", "mean_s": 0.01}, "std_s"),
    (JitterSpec, {"kind": "pareto", "scale_s": 0.01, "shape": 0.0}, "shape"),
    (LossSpec, {"kind": "bernoulli", "rate": 1.0}, "rate"),
    (LossSpec, {"kind": "bernoulli", "rate": -0.1}, "rate"),
    (LossSpec, {"kind": "bursty"}, "kind"),
    (LossSpec, {"kind": "gilbert_elliott", "rate": 0.1, "mean_burst": 0.5}, "mean_burst"),
    (LossSpec, {"kind": "gilbert_elliott", "rate": 0.6, "mean_burst": 1.0}, "rate"),
    (LossSpec, {"kind": "bernoulli", "rate": 0.1, "mean_burst": 3.0}, "mean_burst"),
    (LossSpec, {"rate": 0.1}, "rate"),
    (Outage, {"t_start_s": 1.0, "t_end_s": 1.0}, "t_end_s"),
    (Outage, {"t_start_s": 1.0, "t_end_s": float("inf")}, "t_end_s"),
    (DirectionSpec, {"latency_s": -0.001}, "latency_s"),
    (DirectionSpec, {"latency_s": True}, "latency_s"),
    (DirectionSpec, {"duplicate_p": 1.5}, "duplicate_p"),
    (DirectionSpec, {"reorder_p": 0.1}, "reorder_delay_s"),
    (DirectionSpec, {"baud": 0.0}, "baud"),
    (DirectionSpec, {"baud": -9600.0}, "baud"),
    (DirectionSpec, {"queue_limit": -1}, "queue_limit"),
    (DirectionSpec, {"queue_limit": 2.0}, "queue_limit"),
    (DirectionSpec, {"outages": ((1.0, 2.0),)}, r"outages\[0\]"),
    (DirectionSpec, {"jitter": "uniform"}, "jitter"),
    (DirectionSpec, {"in_order": True, "jitter": JitterSpec("pareto", scale_s=0.001, shape=1.0)}, "in_order"),
    (LinkSpec, {"up": None}, "up"),
]


@pytest.mark.parametrize(("cls", "kwargs", "name"), BAD, ids=[f"{c.__name__}-{n}" for c, _, n in BAD])
def test_bad_values_raise_naming_the_field(cls: type, kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name}(?!\w)"):
        cls(**kwargs)


def test_specs_freeze_their_containers() -> None:
    spec = DirectionSpec(outages=[Outage(0.0, 1.0)], per_message={"ATTITUDE": DirectionSpec(latency_s=0.1)})
    assert isinstance(spec.outages, tuple) and isinstance(spec.per_message, FrozenDict)
    hash(spec)
    assert set(STAT_KEYS) <= set(offer(spec, 3).stats)


def test_draws_are_the_counter_generators_at_ordinal_times_width_plus_slot() -> None:
    """Bernoulli loss: message n is lost exactly when uniform(seed, stream, n * 8 + 0) < rate, and its jitter
    is round(uniform(seed, stream, n * 8 + 1) * width) us, on the direction's own stream."""
    from mavlink_bridge.counter_rng import uniform
    from mavlink_bridge.link import LINK_WIDTH

    spec = DirectionSpec(latency_s=0.01, jitter=JitterSpec("uniform", width_s=0.004),
                         loss=LossSpec("bernoulli", rate=0.3))
    for name, stream in LINK_STREAMS.items():
        link = LinkDirection(spec, 42, stream=stream)
        for n in range(300):
            t = n * 0.01
            due = link.submit(t, b"x", "ATTITUDE")
            lost = uniform(42, stream, n * LINK_WIDTH) < 0.3
            jitter_us = round(uniform(42, stream, n * LINK_WIDTH + 1) * 4000.0)
            assert (due is None) == lost, (name, n)
            if not lost:
                assert round(due * 1e6) == round(t * 1e6) + 10_000 + jitter_us, (name, n)


@pytest.mark.parametrize("loss", [LossSpec(), LossSpec("bernoulli", rate=0.3), LossSpec("gilbert_elliott", rate=0.2,
                                                                                         mean_burst=4.0)],
                         ids=["none", "bernoulli", "gilbert_elliott"])
def test_delay_only_direction_draws_slot_0_and_runs_the_loss_model_per_message(loss: LossSpec) -> None:
    """A direction with only latency and loss (its short submit path, loss fates drawn a block at a time):
    message n's fate follows uniform(seed, stream, n * 8) through the loss model, one message at a time,
    across several blocks; a delivered one is due exactly latency after it was offered."""
    from mavlink_bridge.counter_rng import uniform
    from mavlink_bridge.link import LINK_WIDTH

    spec = DirectionSpec(latency_s=0.02, loss=loss)
    n_messages = 5000  # more than two blocks of draws
    for stream in LINK_STREAMS.values():
        link = LinkDirection(spec, 9, stream=stream)
        bad = started = False
        for n in range(n_messages):
            t = n * 0.001
            due = link.submit(t, b"x", "ATTITUDE" if n % 3 else "HEARTBEAT")
            g = uniform(9, stream, n * LINK_WIDTH)
            if loss.kind == "bernoulli":
                lost = g < loss.rate
            elif loss.kind == "gilbert_elliott":
                if not started:
                    started, bad = True, g < loss.rate
                else:
                    bad = not (g < loss.p_bad_to_good) if bad else g < loss.p_good_to_bad
                lost = bad
            else:
                lost = False
            assert (due is None) == lost, (stream, n)
            if not lost:
                assert round(due * 1e6) == round(t * 1e6) + 20_000, (stream, n)


@pytest.mark.parametrize("in_order", [False, True])
@pytest.mark.parametrize("loss", [LossSpec(), LossSpec("bernoulli", rate=0.1), LossSpec("gilbert_elliott", rate=0.1,
                                                                                         mean_burst=3.0)],
                         ids=["none", "bernoulli", "gilbert_elliott"])
def test_delay_only_path_equals_the_general_path(loss: LossSpec, in_order: bool) -> None:
    """The short path of a latency-and-loss direction gives what the general pipeline gives for the same
    messages: the same spec with a per_message entry for a type never offered takes the general path."""
    spec = DirectionSpec(latency_s=0.02, loss=loss, in_order=in_order)
    general = spec.with_message("NEVER_OFFERED")
    a, b = LinkDirection(spec, 31), LinkDirection(general, 31)
    returned_a, returned_b, popped_a, popped_b = [], [], [], []
    for k in range(3000):  # more than one block of draws
        t = k * 0.01
        for msg_type in ("ATTITUDE", "ATTITUDE_QUATERNION") + (("HEARTBEAT",) if k % 100 == 0 else ()):
            data = (k, msg_type)
            returned_a.append(a.submit(t, data, msg_type))
            returned_b.append(b.submit(t, data, msg_type))
        popped_a.append(a.pop_due(t))
        popped_b.append(b.pop_due(t))
    assert returned_a == returned_b and popped_a == popped_b
    assert a.fates() == b.fates() and a.stats == b.stats
    for msg_type in ("ATTITUDE", "HEARTBEAT", None):
        assert direction_summary(a, spec, msg_type)["observed"] == direction_summary(b, spec, msg_type)["observed"]
    assert drain(a) == drain(b)
