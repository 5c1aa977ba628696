"""Coverage-guided fuzzing with atheris (optional: ``pip install atheris``; CI does not need it).

Two targets, each a libFuzzer entry point over raw bytes:

* ``scenario``: the bytes are a scenario file (in a copy of ``scenarios/`` so relative vehicle paths
  resolve); :func:`sitl.scenario.load_scenario` must return a spec or raise ScenarioError, nothing else.
* ``endpoint``: the bytes are one UDP datagram sent to an :class:`~mavlink_bridge.endpoint.Endpoint`;
  ``poll()`` must not raise and the endpoint must count the datagram's frames exactly as the independent
  framer of tests/test_fuzz_receive.py cuts them.

Usage (libFuzzer flags after the target)::

    python tests/atheris_harness.py scenario -runs=100000 [CORPUS_DIR ...]
    python tests/atheris_harness.py endpoint -max_total_time=600

``tests/test_fuzz_atheris.py`` runs each target briefly when atheris is installed and skips otherwise.
With no corpus directory given, the scenario target seeds itself with the committed scenario files.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import atheris

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

# Heavy dependencies first, uninstrumented (instrumenting numpy and scipy costs ~15 s of start-up); then
# the code under test and PyYAML's Python parts, instrumented for coverage guidance.
import numpy  # noqa: E402,F401
import scipy.stats  # noqa: E402,F401
from pymavlink.dialects.v20 import common  # noqa: E402,F401

with atheris.instrument_imports(include=["yaml", "sitl", "controller", "mavlink_bridge"]):
    import yaml  # noqa: F401  (instrumented: its parser is what the scenario bytes drive)

    from sitl.errors import ScenarioError
    from sitl.scenario import load_scenario

    from mavlink_bridge.endpoint import Endpoint


def scenario_target(workdir: Path):
    target = workdir / "scenarios" / "examples" / "atheris.yaml"

    def one(data: bytes) -> None:
        target.write_bytes(data)
        try:
            load_scenario(target)
        except ScenarioError as exc:
            if not str(exc).startswith(f"{exc.source}: "):
                raise AssertionError(f"message does not start with its file: {exc}") from None

    return one


def endpoint_target():
    from test_fuzz_receive import Feeder, expected_counts, frame_units, free_udp_port

    ep = Endpoint(f"udpin:127.0.0.1:{free_udp_port()}", 1, 1, bookkeeping=False).start()
    feeder = Feeder(ep)

    def one(data: bytes) -> None:
        datagram = data[:65507]
        units = frame_units(datagram)
        got, delta = feeder.batch([datagram])
        if delta != +expected_counts(units):
            raise AssertionError(f"counters {dict(delta)} != oracle {dict(expected_counts(units))} for {datagram!r}")
        if [bytes(m.get_msgbuf()) for m in got] != [u for k, u in units if k == "valid"]:
            raise AssertionError(f"received frames differ from the oracle's for {datagram!r}")

    return one


def _seed_frames() -> list[bytes]:
    """MAVLink 2, MAVLink 1 and signed frames of the loop's messages, alone and several to a datagram."""
    from test_fuzz_receive import pack, sign_frame

    msgs = [common.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
            common.MAVLink_attitude_message(10, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03),
            common.MAVLink_set_actuator_control_target_message(10_000, 0, 1, 1, [0.5] * 8),
            common.MAVLink_statustext_message(6, b"hello")]
    frames = [pack(m, 1, 191, i, v) for i, m in enumerate(msgs) for v in ("v2", "v1", "signed")]
    frames.append(sign_frame(msgs[1], bytes(32), 0, 10**12, 1, 1, 9))
    return frames + [b"".join(frames[:6]), b"".join(frames)]


def main(argv: list[str]) -> None:
    if len(argv) < 2 or argv[1] not in ("scenario", "endpoint"):
        sys.exit(f"usage: {argv[0]} scenario|endpoint [libFuzzer flags] [CORPUS_DIR ...]")
    which, rest = argv[1], argv[2:]
    with tempfile.TemporaryDirectory(prefix="atheris-") as tmp:
        workdir = Path(tmp)
        if which == "scenario":
            shutil.copytree(REPO / "scenarios", workdir / "scenarios")
            if not any(not a.startswith("-") for a in rest):  # no corpus given: seed with the real files
                corpus = workdir / "corpus"
                corpus.mkdir()
                for p in sorted((REPO / "scenarios").rglob("*.yaml")):
                    shutil.copy(p, corpus / f"{p.parent.name}-{p.name}")
                rest = [*rest, str(corpus)]
            one = scenario_target(workdir)
        else:
            if not any(not a.startswith("-") for a in rest):  # no corpus given: seed with real frames
                corpus = workdir / "corpus"
                corpus.mkdir()
                for i, frame in enumerate(_seed_frames()):
                    (corpus / f"frame-{i}").write_bytes(frame)
                rest = [*rest, str(corpus)]
            one = endpoint_target()
        os.chdir(workdir)  # messages name files relative to the working directory
        atheris.Setup([argv[0], *rest], one)
        atheris.Fuzz()


if __name__ == "__main__":
    main(sys.argv)
