"""The real sensors process with every fault mode, read over real Zenoh through `read_room`.

One router, one sensors process (faults given on its command line, then changed over the bus at
run time), and this test's own Zenoh session as the robot. Every room's verdict must be its true
one or `inconclusive`, the process must never crash, and nothing may be left running.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import wait_for

from deploy.launcher import free_port
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.hazards import INCONCLUSIVE, SAFE, classify
from qlacs_kernel.io.bus import BusSettings, close_session, open_session
from qlacs_kernel.io.lanes import reliable_put
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.sensor_faults import parse_sensor_fault
from robot_agent.sensing import read_room
from sensor_sim.truth import GroundTruth

pytestmark = pytest.mark.processes

TIMEOUT_S = 0.3
ATTEMPTS = 3
SEED = 1
LEASE = ["--lease-ms", "1000"]

#: Faults given on the command line, and a word of the problem each must produce.
CLI_FAULTS = {
    "A:rc:stuck": ("A", "stuck"),
    "A:tg:flap:period=1": ("A", None),  # flaps back: tg is read on the second attempt
    "B:tg:dropout": ("B", "tg: no reply after 3 attempts"),
    "C:tg:slow:delay=2": ("C", "tg: no reply after 3 attempts"),
    "D:tg:spike": ("D", "methane CH4:"),
    "E:tg:nan": ("E", "missing or not a number"),
    "F:rc:range": ("F", "outside the plausible range"),
    "G:tg:drift:rate=2": ("G", "oxygen O2:"),
    "*:rc:slow:delay=0.05": (None, None),  # late, but in time: held queries do not block
}


def _query(session, keys: Keys):
    """The robot's side of a sensor query: the first reply that decodes, or None."""

    def query(room: str, kind: str, timeout_s: float) -> p.SensorReading | None:
        for reply in session.get(keys.sensor(room, kind), timeout=timeout_s):
            if reply.ok is None:
                continue
            try:
                return p.decode(reply.ok.payload.to_bytes(), expect=p.SensorReading).msg
            except ProtocolError:
                continue
        return None

    return query


def _spawn(argv: list[str], log: Path) -> subprocess.Popen:
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, *argv], stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)


def _stop(proc: subprocess.Popen) -> int:
    """SIGTERM, wait, then SIGKILL: always reaped."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait(10)


def test_every_sensor_fault_over_zenoh(qlacs, tmp_path):
    mission = qlacs.mission_id()
    endpoint = qlacs.endpoint()
    keys = Keys(mission)
    mine = load_mine("2ee")
    truth = GroundTruth(list(mine.rooms), mine.truth, SEED).truth
    expected = {room: classify(values).verdict for room, values in truth.items()}
    assert set(expected.values()) == {SAFE}

    procs: list[subprocess.Popen] = []
    session = None
    try:
        router = _spawn(["-m", "deploy", "router", "--listen", endpoint, *LEASE],
                        tmp_path / "router.log")
        procs.append(router)
        wait_for(lambda: "router ready" in (tmp_path / "router.log").read_text(), 15, "router")
        fault_args = [arg for spec in CLI_FAULTS for arg in ("--fault", spec)]
        sensors = _spawn(["-m", "sensor_sim", "--mission", mission, "--mine", "2ee",
                          "--seed", str(SEED), "--connect", endpoint, "--listen",
                          f"tcp/127.0.0.1:{free_port()}", *LEASE, *fault_args, "-v"],
                         tmp_path / "sensors.log")
        procs.append(sensors)
        session = open_session(BusSettings(connect=(endpoint,)))
        wait_for(lambda: any(r.ok for r in session.liveliness().get(
            keys.alive("sensors", "main"), timeout=0.5)), 15, "the sensors' token")
        query = _query(session, keys)

        def read(room):
            got = read_room(query, room, timeout_s=TIMEOUT_S, attempts=ATTEMPTS)
            assert got.verdict.verdict in (expected[room], INCONCLUSIVE), (room, got)
            assert sensors.poll() is None, "the sensors process died"
            return got

        # Faults from the command line: every faulty room is inconclusive, and says why.
        for spec, (room, word) in CLI_FAULTS.items():
            if word is None:
                continue
            got = read(room)
            assert got.verdict.verdict == INCONCLUSIVE, (spec, got)
            assert any(word in problem for problem in got.problems), (spec, got.problems)
            assert all(f"{x} (inconclusive)" in got.verdict.reasons for x in got.problems)
        assert read("A").attempts["tg"] == 2  # flap: silent once, then a good reply

        # Faults on the bus: bad commands are rejected and counted, the process goes on.
        enc = p.Encoder("test")
        fault_key = keys.fault("sensors")

        def command(action: str, params: dict) -> None:
            reliable_put(session, fault_key, enc.encode(
                p.Fault(action=action, target="sensors", params=params)))

        reliable_put(session, fault_key, b"\x93not a fault")
        command("sensor", {"room": "A", "kind": "tg", "mode": "melt"})
        command("sensor", {"room": "Z", "kind": "tg", "mode": "nan"})
        command("drop", {"p": 1.0})
        command("clear", {})
        wait_for(lambda: all(read(room).verdict.verdict == SAFE for room in mine.rooms), 10,
                 "every room safe once the faults are cleared")

        command("sensor", parse_sensor_fault("C:tg:nan").to_params())
        command("sensor", parse_sensor_fault("B:*:slow:delay=0.1").to_params())
        wait_for(lambda: read("C").verdict.verdict == INCONCLUSIVE, 10, "the bus fault on C")
        got = read("B")
        assert got.verdict.verdict == SAFE and got.attempts == {"rc": 1, "tg": 1}, got
        assert read("D").verdict.verdict == SAFE

        assert sensors.poll() is None, "the sensors process died"
        assert _stop(sensors) == 0
        log = (tmp_path / "sensors.log").read_text()
        assert "Traceback" not in log
        assert "sensors rejected a message" in log
        assert "rejected messages: {" in log
    finally:
        if session is not None:
            close_session(session)
        for proc in reversed(procs):
            _stop(proc)
