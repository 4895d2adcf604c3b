"""The AirRobot's MAVLink link: addresses, signing keys, MAVLink 2 signing against a plain pymavlink peer,
the GCS failsafe, the geofence, SYS_STATUS, a lost link, and 10 000 bad packets during a flight."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from dlrobo.cli import make_app
from dlrobo.errors import BadInputError
from dlrobo.types import PositionTarget
from dlrobo_airrobot import link
from dlrobo_airrobot.backend import AirRobotBackend, LinkError, LinkLostError, _free_udp_port

runner = CliRunner()


@pytest.mark.parametrize(
    ("address", "says"),
    [
        ("nonsense::", "cannot parse the MAVLink address"),
        ("udpout:127.0.0.1:99999", "cannot parse the MAVLink address"),
        ("udpout:256.1.1.1:14550", "cannot resolve the host '256.1.1.1'"),
        ("garbage", "no serial port 'garbage'"),
        ("/dev/ttyUSB9,57600", "no serial port '/dev/ttyUSB9'"),
        ("/dev/ttyUSB9,fast", "bad baud rate 'fast'"),
        ("/dev/null,57600", "cannot open the MAVLink address '/dev/null,57600'"),  # exists, not a serial port
    ],
)
def test_a_bad_address_is_refused_at_once_in_one_line(tmp_path, address, says):
    result = runner.invoke(make_app(), ["avoid", "fly", "--address", address, "--results", str(tmp_path)])
    assert result.exit_code == 2 and says in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_signing_keys_are_checked_and_written_as_mavproxy_derives_them(tmp_path):
    (tmp_path / "short").write_bytes(b"x" * 31)
    (tmp_path / "zero").write_bytes(bytes(32))
    for name, says in (("missing", "no such file"), ("short", "31 bytes"), ("zero", "all zero"), (".", "cannot read")):
        with pytest.raises(BadInputError, match=says):
            link.read_key(tmp_path / name)
    result = runner.invoke(make_app(), ["avoid", "fly", "--signing-key", str(tmp_path / "short")])
    assert result.exit_code == 2 and "31 bytes" in result.stderr
    key = link.read_key(link.write_key(tmp_path / "k", "correct horse"))
    assert key.hex().startswith("4104d36f8da2c254")  # SHA-256("correct horse"), as MAVProxy's `signing setup`
    assert (tmp_path / "k").stat().st_mode & 0o777 == 0o600
    assert link.read_key(link.write_key(tmp_path / "r")) != key


class Peer:
    """A ground station written with pymavlink alone (not dlrobo's link code): what a third party sends."""

    def __init__(self, port: int) -> None:
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        self.link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250, dialect="ardupilotmega")
        for _ in range(40):  # until the vehicle has started and knows where we are
            self.link.mav.heartbeat_send(6, 8, 0, 0, 0)
            if self.link.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) is not None:
                return
        raise AssertionError("no HEARTBEAT from the vehicle")

    def sign(self, key: bytes | None) -> None:
        if key is None:
            self.link.disable_signing()
        else:  # pymavlink's own call, new link id each time: a new stream for the vehicle
            self.link.setup_signing(key, sign_outgoing=True, link_id=int.from_bytes(os.urandom(1)) | 1)

    def set_param(self, name: str, value: float) -> bytes:
        msg = self.link.mav.param_set_encode(1, 1, name.encode(), value, 9)
        self.link.mav.send(msg)
        return bytes(msg.get_msgbuf())

    def read(self, name: str, timeout: float = 1.5) -> float | None:
        time.sleep(0.1)
        while self.link.recv_match(blocking=False) is not None:  # answers to earlier sets
            pass
        self.link.mav.param_request_read_send(1, 1, name.encode(), -1)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.link.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None and msg.param_id == name:
                assert msg.get_signed() == (self.link.mav.signing.secret_key is not None)
                return msg.param_value
        return None


def _ctrl_c_default() -> None:
    """In the child before it runs: Ctrl-C as a terminal delivers it, even where the suite itself runs in the
    background of a non-interactive shell (which starts it, and so its children, with SIGINT ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_a_signing_vehicle_obeys_only_signed_fresh_messages_from_a_plain_pymavlink_peer(tmp_path):
    key, other, new = (bytes([b]) * 32 for b in (1, 2, 3))
    (tmp_path / "key").write_bytes(key)
    port = _free_udp_port()
    sim = [sys.executable, "-m", "dlrobo_airrobot", "sim", "--address", f"udpin:127.0.0.1:{port}"]
    process = subprocess.Popen([*sim, "--signing-key", str(tmp_path / "key")], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, preexec_fn=_ctrl_c_default)  # fmt: skip
    try:
        peer = Peer(port)  # its heartbeats are unsigned: dropped
        peer.sign(key)
        rejected = peer.read("SIM_RX_REJECT")
        peer.sign(None)
        peer.set_param("SIM_SEED", 5)  # unsigned: 1
        peer.sign(other)
        peer.set_param("SIM_SEED", 6)  # wrong key: 2
        peer.sign(key)
        assert peer.read("SIM_SEED") == 0.0
        old = peer.set_param("SIM_SEED", 9)
        assert peer.read("SIM_SEED") == 9.0
        peer.set_param("SIM_SEED", 11)
        assert peer.read("SIM_SEED") == 11.0
        peer.link.port.sendto(old, ("127.0.0.1", port))  # a replay: its timestamp is old: 3
        assert peer.read("SIM_SEED") == 11.0 and peer.read("SIM_RX_REJECT") == rejected + 3
        peer.sign(None)
        peer.link.mav.radio_status_send(200, 180, 50, 0, 0, 0, 0)  # unsigned by design: let through
        peer.sign(key)
        assert peer.read("SIM_RX_REJECT") == rejected + 3
        peer.link.mav.setup_signing_send(1, 1, list(new), link.timestamp_now())  # signed with the old key
        time.sleep(0.3)
        assert peer.read("SIM_SEED", timeout=1.0) is None  # the old key no longer works
        peer.sign(new)
        assert peer.read("SIM_SEED") == 11.0
        peer.link.close()
    finally:
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=10)
    assert process.returncode == 130 and "(signed)" in out and "Traceback" not in err


def test_the_standalone_simulator_writes_keys_and_refuses_to_overwrite_one(tmp_path):
    from dlrobo_airrobot.__main__ import app

    assert runner.invoke(app, ["keygen", str(tmp_path / "k")]).exit_code == 0
    again = runner.invoke(app, ["keygen", str(tmp_path / "k")])
    assert again.exit_code == 1 and "--force" in str(again.exception)
    assert len(link.read_key(tmp_path / "k")) == 32


def test_no_gcs_heartbeat_holds_then_lands_and_a_silent_vehicle_is_a_lost_link():
    with AirRobotBackend() as v:
        v.set_param("FS_GCS_TIMEOUT", 1.0)
        v.reset(seed=3, obstacle_class="poles", speedup=5)
        start = v.fly_to(PositionTarget(*(v.vehicle_state().position_ned + [2.0, 0.0, 0.0])))
        v._beating.set()  # the ground station stops sending heartbeats
        v._beat.join()
        v._await("HEARTBEAT", 4.0, accept=lambda m: m.custom_mode == 17)  # BRAKE
        held = v._fresh_state()
        assert np.linalg.norm(held.position_ned - start.position_ned) < 0.3
        v._await("HEARTBEAT", 4.0, accept=lambda m: m.custom_mode == 9)  # LAND
        v._await("HEARTBEAT", 20.0, accept=lambda m: not m.base_mode & 128)  # disarmed on the ground
        landed = v._fresh_state()
        assert landed.position_ned[2] == pytest.approx(-0.5, abs=0.05) and not v.experimenter().collided()
        assert any("GCS Failsafe" in t for t in v._texts)
        with pytest.raises(LinkError, match="left GUIDED for LAND"):
            v.fly_to(PositionTarget(*landed.position_ned))
        os.kill(v._process.pid, signal.SIGSTOP)  # the vehicle falls silent
        try:
            with pytest.raises(LinkLostError, match="lost the link to the vehicle"):
                v.vehicle_state()
        finally:
            os.kill(v._process.pid, signal.SIGCONT)


@pytest.fixture(scope="module")
def vehicle():
    with AirRobotBackend() as v:
        yield v


def test_sys_status_marks_the_simulated_sensors_healthy_and_the_fence_refuses_far_targets(vehicle):
    from pymavlink import mavutil

    vehicle.reset(seed=3, obstacle_class="poles", speedup=5)
    status = vehicle._await("SYS_STATUS", 3.0)
    fence = mavutil.mavlink.MAV_SYS_STATUS_GEOFENCE
    present = status.onboard_control_sensors_present
    assert present == status.onboard_control_sensors_enabled == status.onboard_control_sensors_health
    assert present & fence and present & mavutil.mavlink.MAV_SYS_STATUS_SENSOR_GPS
    vehicle.set_param("FENCE_RADIUS", 8.0)
    try:
        here = vehicle.vehicle_state().position_ned
        with pytest.raises(LinkError, match="refused the target .*FENCE_RADIUS 8"):
            vehicle.fly_to(PositionTarget(here[0] + 9.0, here[1], here[2]))
        assert np.linalg.norm(vehicle.vehicle_state().position_ned - here) < 0.3
    finally:
        vehicle.set_param("FENCE_RADIUS", 60.0)


def _fuzz(port: int, gcs_port: int, n: int, seconds: float, seed: int = 0) -> None:
    """n bad packets at the vehicle (random bytes, bit-flipped real messages, truncated image chunks),
    paced over `seconds` on loopback, and n // 10 truncated image chunks at the ground station."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    rng = np.random.default_rng(seed)
    enc = mavlink.MAVLink(None, srcSystem=254, srcComponent=1)
    real = [
        enc.param_set_encode(1, 1, b"SIM_SEED", 42.0, 9),
        enc.set_position_target_local_ned_encode(0, 1, 1, 1, 0x0DFC, 50.0, 0.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0),
        enc.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0),  # disarm
        enc.command_long_encode(1, 1, 176, 0, 1, 9, 0, 0, 0, 0, 0),  # LAND
    ]
    chunk = enc.encapsulated_data_encode(0, list(range(253))).pack(enc)
    packets = [bytes(m.pack(enc)) for m in real]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        t0 = time.monotonic()
        for i in range(n):
            kind = i % 3
            if kind == 0:
                data = bytes([rng.choice([0xFD, 0xFE, 0x00])]) + rng.bytes(int(rng.integers(0, 280)))
            elif kind == 1:
                data = bytearray(packets[i % len(packets)])
                for bit in rng.choice(len(data) * 8, size=int(rng.integers(1, 4)), replace=False):
                    data[bit // 8] ^= 1 << (bit % 8)
            else:
                data = chunk[: int(rng.integers(1, len(chunk) - 1))]
            s.sendto(bytes(data), ("127.0.0.1", port))
            if i % 10 == 0:
                s.sendto(chunk[: int(rng.integers(1, len(chunk) - 1))], ("127.0.0.1", gcs_port))
            pause = t0 + seconds * (i + 1) / n - time.monotonic()
            if pause > 0:
                time.sleep(pause)


def _trial(vehicle, scene_set=lambda: None) -> dict:
    """A flight of the avoidance experiment: a scene, one frame, the first motion, flown; `scene_set` is
    called once the scene is reset."""
    from dlrobo_avoid.flight import fly

    vehicle.reset(seed=7, obstacle_class="trees", speedup=10)
    scene_set()
    image = vehicle.capture_image()
    lab = vehicle.experimenter()
    avoided = fly(vehicle, lab, "diagonal-left")
    return {"image": image, "avoided": avoided, "end": vehicle.vehicle_state().position_ned}


def test_ten_thousand_bad_packets_during_a_flight_are_counted_and_change_nothing(vehicle):
    clean_start = time.monotonic()
    clean = _trial(vehicle)
    seconds = time.monotonic() - clean_start
    bad_before = vehicle.param("SIM_RX_BAD")
    gcs_port = vehicle.link.port.getsockname()[1]
    port = int(vehicle.vehicle_address.rsplit(":", 1)[1])
    fuzzer = threading.Thread(target=_fuzz, args=(port, gcs_port, 10_000, 0.8 * seconds))
    fuzzed = _trial(vehicle, fuzzer.start)  # the scene reset first (a flood may drop its few replies), then fuzzed
    fuzzer.join()
    counted = vehicle.param("SIM_RX_BAD") - bad_before
    assert 9_500 <= counted <= 10_000, counted  # every datagram counted once (a few lost to the socket buffer)
    assert np.array_equal(fuzzed["image"], clean["image"]) and fuzzed["avoided"] == clean["avoided"]
    assert np.linalg.norm(fuzzed["end"] - clean["end"]) < 0.5
    assert vehicle.param("SIM_SEED") == 7.0 and vehicle.vehicle_state().armed  # no stray command got through
