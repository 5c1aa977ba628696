"""The scenario's ``link`` acting on real MAVLink runs (flight model and companion as two processes), and
what the runs measure of it.

In lockstep the flight model applies the link in simulated time (:mod:`aismc_sitl.flight_model`): each message
it sends is offered to the ``down`` direction at the step's sim time and written to the socket at the
first step at or after its delivery time, everything due at one step in one datagram; each rotor command
that reaches the socket is offered to ``up`` at the step's sim time and applied at the first step at or
after its delivery time. The flight model waits for an answer only when the datagram it released holds an
ATTITUDE newer than every one delivered before (the companion answers exactly those), so a run is
reproducible bit for bit from its seed.

Fixed-latency formula. Let T be the step (1 / control_rate_hz) and t_k = kT. Sample k is offered to
``down`` at t_k and is due at t_k + L_down; messages leave only at step times, so it reaches the companion
at the first step at or after that, t_k + T ceil(L_down / T). The companion answers it at once (sim time
stands still while the flight model waits), the answer is offered to ``up`` at that step's time and
applied at the first step at or after its due time, T ceil(L_up / T) later. So every applied command is

    cmd_age = T ceil(L_down / T) + T ceil(L_up / T)

old. At 100 Hz: 20 ms each way gives 2 + 2 steps = 0.04 s; 15 ms gives ceil(1.5) = 2 steps each way, 0.04
s too. The flight model logs ``cmd_age_s`` as (k - j) T for a command answering sample j applied at step k,
so the value is the float 4 * 0.01, which is 0.04 exactly.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from aismc_sitl import ExitStatus, run_scenario
from aismc_sitl.launcher import free_udp_port
from sitl.runner import read_timeseries

# slow: starts processes or runs long simulations; `pytest -m "not slow"` is the quick development run
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
S1 = REPO / "scenarios" / "paper" / "scenario1-nominal.yaml"
QUICK = REPO / "scenarios" / "examples" / "quick.yaml"
LINK = REPO / "scenarios" / "link"
UP_TYPE = "SET_ACTUATOR_CONTROL_TARGET"


def vehicle_link(result):
    """The flight model's link summary (vehicle_summary.json ``link``) as merged into summary.json."""
    return result.summary["link"]["vehicle"]["link"]


def tracking_error(data):
    """Per step, the largest absolute tracking error of the three axes (rad; the reference at the step's time)."""
    return np.max(np.abs(np.vstack([data[a] - data[f"{a}_ref"] for a in ("roll", "pitch", "yaw")])), axis=0)


@pytest.mark.parametrize("latency_s", [0.02, 0.015])
def test_fixed_latency_gives_the_exact_command_age(tmp_path, latency_s):
    r = run_scenario(LINK / "latency-20ms.yaml", transport="mavlink", out_dir=tmp_path,
                     overrides={"duration_s": 3.0, "link.both.latency_s": latency_s})
    assert r.status is ExitStatus.COMPLETED, r.summary.get("failure")
    d = r.data
    t, age = d["t"], d["cmd_age_s"]
    first = 4  # sample 0 is delivered at step 2 and its answer applied at step 4
    assert np.all(np.isnan(age[:first])) and np.all(d["stale_state"][:first] == 4)  # waiting, hover
    assert np.all(age[first:] == 0.04), np.unique(age[first:])
    assert np.all(d["stale_state"][first:] == 0)
    # The command in effect at step k answers sample k - 4: its time stamp is that sample's ms.
    vehicle = read_timeseries(tmp_path / "vehicle.csv")
    np.testing.assert_array_equal(np.round(vehicle["cmd_time_s"][first:] * 1000), np.round(t[:-first] * 1000))
    link = vehicle_link(r)
    assert link["mode"] == "sim_time" and link["emulated"]
    for name in ("down", "up"):
        obs = link[name]["observed"]
        assert obs["lost"] == 0 and obs["delay_s"]["median"] == obs["delay_s"]["max"] == latency_s
        assert link[name]["configured"]["latency_s"] == latency_s
    assert r.summary["link_observed"]["cmd_age_median_s"] == 0.04
    assert r.summary["link"]["vehicle"]["lockstep"]["timeouts"] == 0


LOSSY_JITTERY = {
    "duration_s": 5.0,
    "link.both.latency_s": 0.01,
    "link.both.jitter": {"kind": "uniform", "width_s": 0.02},
    "link.both.loss": {"kind": "bernoulli", "rate": 0.1},
    "link.both.duplicate_p": 0.05,
    "link.both.reorder_p": 0.05,
    "link.both.reorder_delay_s": 0.03,
}


def test_lockstep_with_a_lossy_jittery_link_is_reproducible_from_the_seed(tmp_path):
    runs = {}
    for name, seed in (("a", 1), ("b", 1), ("c", 2)):
        runs[name] = run_scenario(S1, transport="mavlink", seed=seed, overrides=LOSSY_JITTERY, out_dir=tmp_path / name)
        assert runs[name].status is ExitStatus.COMPLETED, runs[name].summary.get("failure")
        # The flight model waited for exactly the samples the companion answered (none timed out, no
        # answer came unasked): the condition for a run to be reproducible.
        assert runs[name].summary["link"]["vehicle"]["lockstep"]["timeouts"] == 0
        assert vehicle_link(runs[name])["unsolicited_answers"] == 0
    csv = {name: (tmp_path / name / "timeseries.csv").read_bytes() for name in runs}
    assert csv["a"] == csv["b"]
    assert csv["a"] != csv["c"]
    # The link did act: losses, duplicates, reordering and spread delays in both directions.
    for name in ("down", "up"):
        obs = runs["a"].summary["link"]["vehicle"]["link"][name]["all_types"]
        assert obs["lost"] > 0 and obs["duplicated"] > 0 and obs["reordered"] > 0, (name, obs)
    assert runs["a"].summary["link_observed"]["cmd_age_max_s"] > runs["a"].summary["link_observed"]["cmd_age_median_s"]


def test_bernoulli_down_loss_is_in_the_binomial_interval_and_the_summary_says_so(tmp_path):
    p = 0.1
    r = run_scenario(S1, transport="mavlink", out_dir=tmp_path,
                     overrides={"link.down.loss": {"kind": "bernoulli", "rate": p}})
    assert r.status is ExitStatus.COMPLETED, r.summary.get("failure")
    delivered = r.data["delivered"]
    n = len(delivered)
    assert n == 3000 and set(np.unique(delivered)) <= {0.0, 1.0}
    lost = int(np.sum(delivered == 0.0))
    lo, hi = stats.binom.interval(0.999, n, p)
    assert lo <= lost <= hi, (lost, lo, hi)
    fraction = lost / n
    down = vehicle_link(r)["down"]
    assert down["msg_type"] == "ATTITUDE" and down["configured"]["loss"]["rate"] == p
    assert down["observed"]["offered"] == n and down["observed"]["lost"] == lost
    assert down["observed"]["loss_rate"] == fraction == r.summary["link_observed"]["down_loss_rate"]
    assert vehicle_link(r)["up"]["observed"]["lost"] == 0  # up is ideal here
    # Oracle: the companion answered exactly the delivered samples (no latency: each at its own step).
    companion = read_timeseries(tmp_path / "companion.csv")
    np.testing.assert_array_equal(np.round(companion["t"] * 1000), np.round(r.data["t"][delivered == 1.0] * 1000))


def test_aismc_robust_tracks_scenario_1_through_latency_and_loss(tmp_path):
    """Scenario 1 (30 s), AISMC preset robust, 20 ms latency and 10 % Bernoulli loss in each direction.

    Measured (lockstep, so exact for the scenario's seed 1) with the robust preset derived from the
    vehicle: RMS tracking error roll 0.696e-3, pitch 0.734e-3, yaw 0.339e-3 rad; over seeds 1..7 at most
    0.705e-3, 0.746e-3, 0.356e-3. With an ideal link the same run gives 0.669e-3, 0.713e-3, 0.264e-3: the
    impairment costs about 5 % on roll and pitch and 30 % on yaw. Command age: median 0.04 s, max 0.08 s.
    Bounds asserted: 1.5 x the worst of the seven seeds; that the link acted is asserted from what the
    flight model observed (loss rates, delays, command ages).
    """
    overrides = {"link.both.latency_s": 0.02, "link.both.loss": {"kind": "bernoulli", "rate": 0.1}}
    r = run_scenario(S1, controller="aismc:robust", transport="mavlink", out_dir=tmp_path, overrides=overrides)
    assert r.status is ExitStatus.COMPLETED and not r.summary["diverged"], r.summary.get("failure")
    bounds = {"roll": 1.06e-3, "pitch": 1.12e-3, "yaw": 0.53e-3}
    for axis, bound in bounds.items():
        rms = r.summary["axes"][axis]["rms_error"]
        assert rms < bound, (axis, rms)
    seen = r.summary["link_observed"]
    assert seen["source"] == "flight_model"
    assert seen["cmd_age_median_s"] == 0.04 and seen["cmd_age_max_s"] <= 0.12
    for name in ("down", "up"):
        assert 0.07 < seen[f"{name}_loss_rate"] < 0.13 and seen[f"{name}_delay_max_s"] == 0.02
    assert r.summary["link"]["vehicle"]["lockstep"]["timeouts"] == 0


@pytest.mark.parametrize("t0", [10.0, 12.0], ids=["at-10s-steady", "at-12s-during-the-roll-step"])
def test_outage_engages_the_stale_policy_and_the_loop_recovers(tmp_path, t0):
    """A 0.5 s outage in both directions (scenarios/link/outage-0.5s.yaml; at 10 s as in the file, and moved
    to 12 s, where the roll reference starts its step from +0.1 to -0.1 rad). Stale policy: hover
    (the launcher's default), stale timeout 0.1 s.

    Measured: the last command before the outage answers the sample at t0 - 0.01 s, so the policy engages
    at t0 + 0.1 s and the rotors decay towards hover until the first sample after the outage, at t0 +
    0.5 s, is answered and applied at that same step ('fresh' 0 s after the outage ends). At 10 s the
    vehicle is at rest at its set-point: the largest tracking error during the outage is 8e-5 rad. At 12 s
    it peaks at 1.97e-2 rad (12.6 s) and is back under 2.5e-3 rad (the ideal run's largest error over
    the whole scenario, 2.36e-3) 0.52 s after the outage ends and stays there. Asserted: 'fresh' within
    0.05 s, the peak under 3e-2 rad, and under 2.5e-3 rad from 0.75 s after the outage to 1.5 s after.
    """
    t1 = t0 + 0.5
    overrides = {"duration_s": t0 + 2.5}
    if t0 != 10.0:
        overrides["link.both.outages"] = [{"t_start_s": t0, "t_end_s": t1}]
    r = run_scenario(LINK / "outage-0.5s.yaml", transport="mavlink", out_dir=tmp_path, overrides=overrides)
    assert r.status is ExitStatus.COMPLETED, r.summary.get("failure")
    d = r.data
    t = d["t"]
    eps = 1e-9
    inside = (t >= t0 - eps) & (t < t1 - eps)
    np.testing.assert_array_equal(d["delivered"], np.where(inside, 0.0, 1.0))
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    stale = [e for e in events if e["event"] == "stale"]
    fresh = [e for e in events if e["event"] == "fresh" and not e["detail"]["first"]]
    assert len(stale) == 1 and t0 <= stale[0]["t_s"] < t1 and stale[0]["detail"]["policy"] == "hover"
    assert stale[0]["t_s"] == pytest.approx(t0 + 0.1, abs=eps)
    assert np.all(d["stale_state"][(t >= stale[0]["t_s"] - eps) & (t < t1 - eps)] == 2)
    assert len(fresh) == 1 and t1 - eps <= fresh[0]["t_s"] <= t1 + 0.05
    assert np.all(d["stale_state"][t >= fresh[0]["t_s"] - eps] == 0)
    err = tracking_error(d)
    assert err.max() < 3e-2
    after = (t >= t1 + 0.75) & (t < t1 + 1.5)
    assert err[after].max() < 2.5e-3, err[after].max()
    obs = vehicle_link(r)["down"]["observed"]
    assert obs["lost_outage"] == 50 and obs["longest_burst"] == 50


def test_dead_peer_behind_an_emulated_link_costs_one_timeout(tmp_path):
    """A bare pymavlink peer answers the first 30 samples it receives (each after a command addressed to
    another vehicle, which must neither end the wait nor be applied), then goes silent: one lockstep
    timeout, then freerun under the stale policy to the end of the run."""
    os.environ.setdefault("MAVLINK20", "1")  # the peer speaks MAVLink 2, as the vehicle does
    from pymavlink import mavutil

    port = free_udp_port()
    sim = subprocess.Popen(
        [sys.executable, "-m", "aismc_sitl.cli", "sim", str(QUICK), "--connect", f"udpin:127.0.0.1:{port}",
         "--clock", "lockstep", "--lockstep-timeout", "0.3", "--set", "duration_s=2",
         "--set", "link.both.latency_s=0.02", "--out", str(tmp_path)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191,
                                      dialect="common")
    hover = 0.5  # any valid control: the run only has to go on
    answered = 0
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            peer.mav.heartbeat_send(18, 8, 0, 0, 4)  # ONBOARD_CONTROLLER, AUTOPILOT_INVALID, ACTIVE
            msg = peer.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT" and msg.system_status == 7:  # POWEROFF: the run has ended
                break
            if msg.get_type() == "ATTITUDE" and answered < 30:
                usec = msg.time_boot_ms * 1000
                peer.mav.set_actuator_control_target_send(usec, 0, 2, 1, [1.0, 1.0, 0.0, 0.0] + [0.0] * 4)
                peer.mav.set_actuator_control_target_send(usec, 0, 1, 1, [hover] * 4 + [0.0] * 4)
                answered += 1
        _, err = sim.communicate(timeout=30)
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.communicate()
        peer.close()
    assert sim.returncode == 0, err
    s = json.loads((tmp_path / "vehicle_summary.json").read_text())
    assert s["status"] == "completed" and s["steps"] == 200
    assert s["lockstep"]["timeouts"] == 1 and s["lockstep"]["resumes"] == 0
    assert s["commands"]["accepted"] == 30 and s["commands"]["refused"]["wrong_target"] == 30
    assert s["link"]["unsolicited_answers"] == 0
    # Sample j is delivered at step j + 2 and its answer applied at step j + 4: commands from step 4 (before:
    # waiting), the last (sample 29) at step 33, fresh 10 steps more (stale timeout 0.1 s): steps 4..43.
    assert s["stale_time_s"]["waiting"] == pytest.approx(0.04, abs=1e-9)
    assert s["stale_time_s"]["fresh"] == pytest.approx(0.40, abs=1e-9)


def test_realtime_runs_through_the_relay_started_by_the_launcher(tmp_path):
    r = run_scenario(QUICK, transport="mavlink", clock="realtime", out_dir=tmp_path,
                     overrides={"duration_s": 3.0, "link.both.latency_s": 0.02})
    assert r.status is ExitStatus.COMPLETED, r.summary.get("failure")
    assert (tmp_path / "relay_summary.json").exists() and (tmp_path / "link.yaml").exists()
    relay = r.summary["link"]["relay"]
    assert relay["exit"] == "terminated" and relay["link"]["down"]["latency_s"] == 0.02
    assert relay["directions"]["down"]["written"] > 250 and relay["directions"]["up"]["written"] > 250
    # The flight model emulated nothing (its link was made ideal); the relay did, in wall time.
    assert vehicle_link(r)["mode"] == "none" and vehicle_link(r)["ideal"]
    assert r.summary["link_observed"]["source"] == "relay"
    age = r.data["cmd_age_s"]
    median = float(np.median(age[np.isfinite(age)]))
    assert 0.04 <= median < 0.07, median
    assert r.data["delivered"].mean() > 0.95
