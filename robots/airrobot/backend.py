"""The AirRobot quadrotor behind MAVLink (vehicle simulator on loopback when no address is given).

The backend is a MAVLink 2 ground station (pymavlink): it sends a GCS heartbeat at 1 Hz from its own
thread (so that the vehicle's GCS failsafe never fires while the task computes), waits for the vehicle's,
switches it to GUIDED, arms and takes off, streams position targets (SET_POSITION_TARGET_LOCAL_NED,
position only, re-sent each second until reached) and fetches camera frames by the image transmission
protocol. `address` (a pymavlink connection string such as `udpout:10.0.0.7:14550` or `/dev/ttyUSB0,57600`,
checked before anything opens) reaches a real or remote vehicle; without one the embedded default spawns
`dlrobo_airrobot.vehicle` in its own process on a free loopback port. `signing_key` (a file of 32 bytes)
signs the link: the ground station signs what it sends and accepts only messages signed with that key;
the embedded simulator gets the same key.

What never breaks a flight: garbage on the link (bytes that fail MAVLink's CRC, foreign or unsigned
messages, truncated image chunks: dropped by pymavlink, counted in `link_errors` and `signature_drops`),
a lost command or parameter (asked again), an image with a missing chunk (asked again, `image_retries`).
What stops it with one clear error: a vehicle that is not heard for `LINK_LOST_S`, one that leaves
GUIDED (its failsafe, or a pilot), and a target the vehicle refuses (its geofence).
"""

from __future__ import annotations

import socket
import threading
import time
from types import MappingProxyType
from typing import Any

import numpy as np

from dlrobo.backend import Backend
from dlrobo.capabilities import Vehicle
from dlrobo.errors import BadInputError, DlroboError
from dlrobo.types import PositionTarget, VehicleState
from dlrobo_airrobot import link

GUIDED = 4
VEHICLE = 1  # the vehicle's system id (ArduPilot's SYSID_THISMAV default)
MODES = {4: "GUIDED", 9: "LAND", 17: "BRAKE"}
TIMEOUT_S = 20.0  # the first HEARTBEAT (the embedded simulator starts in a new process)
LINK_LOST_S = 5.0  # nothing heard from the vehicle for this long: the link is lost
FIRST_FRAME_S = 30.0  # the simulator's renderer starts with the first frame, silent meanwhile
RETRY_S, TRIES = 1.0, 5  # commands and parameters: asked again each second, five times


class LinkError(DlroboError):
    """The vehicle does not answer over MAVLink, or refused what it was asked."""


class LinkLostError(LinkError):
    """Nothing heard from the vehicle for LINK_LOST_S (or its simulator process died)."""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class AirRobotBackend(Backend, Vehicle):
    summary = "Simulated AirRobot AR100-B quadrotor reached over MAVLink"
    kind = "aerial_vehicle"
    capabilities = frozenset({"mavlink_vehicle"})
    limits = MappingProxyType({"max_target_distance_m": 40.0, "max_altitude_m": 10.0})
    #: the forward camera: size, horizontal field of view, fixed pitch (negative: down)
    camera_model = MappingProxyType({"width": 320, "height": 240, "fov_x_rad": 1.0821041362364843, "pitch_rad": -0.1})
    link_errors = 0  # bad frames pymavlink dropped (counted per connection)
    image_retries = 0  # camera images asked for again
    signature_drops = 0  # messages dropped for a missing, wrong or replayed signature
    signed = False

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.link: Any = None
        self.vehicle_address: str | None = None  # where the embedded simulator listens
        self._process: Any = None
        self._stop: Any = None
        self._beat: threading.Thread | None = None
        self._beating = threading.Event()
        self.link_errors = self.image_retries = self.signature_drops = 0
        self._frames = 0
        self._heard = 0.0
        self._mode: int | None = None
        self._texts: list[str] = []  # STATUSTEXT warnings and worse since the last target
        self._state = VehicleState(np.zeros(3), np.zeros(3))
        self._simulated: bool | None = None

    # -- life cycle -------------------------------------------------------------------------------
    def _connect(self) -> None:
        key_file = self.options.get("signing_key")
        key = None if key_file is None else link.read_key(key_file)
        address = self.options.get("address")
        if address is not None:
            link.check_address(address)
        else:  # the embedded default: the simulator on loopback, in its own process
            import multiprocessing as mp  # noqa: PLC0415

            from dlrobo_airrobot.vehicle import run_vehicle  # noqa: PLC0415

            port = _free_udp_port()
            self.vehicle_address = f"udpin:127.0.0.1:{port}"
            ctx = mp.get_context("spawn")
            self._stop = ctx.Event()
            self._process = ctx.Process(target=run_vehicle, args=(self.vehicle_address, self._stop, key), daemon=True)
            self._process.start()
            address = f"udpout:127.0.0.1:{port}"
        try:
            self.link = link.connect(address, system=255, component=190)
        except BadInputError:
            self._close()
            raise
        if key is not None:
            link.sign(self.link, key)
            self.signed = True
        self._lock_sends()
        self._beating.clear()
        self._beat = threading.Thread(target=self._heartbeats, name="gcs-heartbeat", daemon=True)
        self._beat.start()
        self._heard = time.monotonic()
        self._await("HEARTBEAT", TIMEOUT_S, patience=TIMEOUT_S)

    def _close(self) -> None:
        self._beating.set()
        if self._beat is not None:
            self._beat.join(timeout=2)
            self._beat = None
        if self.link is not None:
            self.link.close()
            self.link = None
        if self._process is not None:
            self._stop.set()
            self._process.join(timeout=5)
            if self._process.is_alive():
                self._process.terminate()
            self._process = None
        self._simulated = None

    # -- MAVLink helpers ----------------------------------------------------------------------------
    def _lock_sends(self) -> None:
        """pymavlink's send is not thread-safe (sequence numbers, signing timestamps): one lock for both
        the heartbeat thread and the task's thread."""
        mav, lock = self.link.mav, threading.Lock()
        send = mav.send

        def locked(*args: Any, **kwargs: Any) -> None:
            with lock:
                link.keep_time(self.link)
                send(*args, **kwargs)

        mav.send = locked

    def _heartbeats(self) -> None:
        while not self._beating.wait(1.0):
            try:
                self.link.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            except (OSError, AttributeError):  # the link closed under us
                return

    def _recv(self, timeout: float, patience: float = LINK_LOST_S):
        msg = self.link.recv_match(blocking=True, timeout=timeout)
        now = time.monotonic()
        if msg is not None and msg.get_type() == "BAD_DATA":
            if "signature" in getattr(msg, "reason", ""):
                self.signature_drops += 1
            else:
                self.link_errors += 1
            msg = None
        elif msg is not None and msg.get_srcSystem() == VEHICLE:
            self._heard = now
            self._track(msg, now)
        if now - self._heard > patience:
            raise LinkLostError(f"lost the link to the vehicle: nothing heard for {now - self._heard:.0f} s; "
                            "the flight stopped")  # fmt: skip
        return msg

    def _track(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            position, velocity = np.array([msg.x, msg.y, msg.z], float), np.array([msg.vx, msg.vy, msg.vz], float)
            self._state = VehicleState(position, velocity, self._state.armed, now)
        elif kind == "HEARTBEAT":
            self._mode = int(msg.custom_mode)
            armed = bool(msg.base_mode & 128)
            self._state = VehicleState(self._state.position_ned, self._state.velocity_ned, armed, self._state.timestamp)
        elif kind == "STATUSTEXT" and msg.severity <= 4:  # MAV_SEVERITY_WARNING or worse
            self._texts.append(msg.text.rstrip("\0"))

    def _await(self, kind: str, timeout: float, accept=lambda msg: True, patience: float = LINK_LOST_S):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._process is not None and not self._process.is_alive():
                raise LinkLostError("the AirRobot simulator process died")
            msg = self._recv(0.1, patience)
            if msg is not None and msg.get_type() == kind and accept(msg):
                return msg
        hint = ""
        if self.signature_drops:
            hint = f"; {self.signature_drops} message(s) dropped for their signature: is it signed with this key?"
        elif self.signed:
            hint = "; nothing signed came back: does the vehicle sign with this key?"
        raise LinkError(f"no {kind} from the vehicle within {timeout:.0f} s (is it reachable over MAVLink?){hint}")

    def _ask(self, send, kind: str, accept, what: str):
        """Send, wait RETRY_S for the answer, send again: TRIES times (MAVLink's command and parameter
        protocols both retry, a datagram may be lost)."""
        for _ in range(TRIES):
            send()
            try:
                return self._await(kind, RETRY_S, accept)
            except LinkLostError:
                raise
            except LinkError:
                pass
        raise LinkError(f"the vehicle did not answer {what} after {TRIES} tries")

    @property
    def _errors_on_link(self) -> int:
        return int(getattr(self.link.mav, "total_receive_errors", 0)) + self.link_errors

    def _command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        tries = iter(range(TRIES))
        ack = self._ask(lambda: self.link.mav.command_long_send(1, 1, command, next(tries, TRIES), *p),
                        "COMMAND_ACK", lambda m: m.command == command, f"command {command}")  # fmt: skip
        if ack.result != 0:
            raise LinkError(f"the vehicle refused command {command} (result {ack.result})")
        if command == 176:  # MAV_CMD_DO_SET_MODE: heartbeats sent before the ack say the old mode
            self._mode = int(params[1])

    def set_param(self, name: str, value: float) -> None:
        self._ask(lambda: self.link.mav.param_set_send(1, 1, name.encode(), float(value), 9),
                  "PARAM_VALUE", lambda m: m.param_id.rstrip("\0") == name, f"PARAM_SET {name}")  # fmt: skip

    def param(self, name: str) -> float:
        msg = self._ask(lambda: self.link.mav.param_request_read_send(1, 1, name.encode(), -1), "PARAM_VALUE",
                        lambda m: m.param_id.rstrip("\0") == name, f"PARAM_REQUEST_READ {name}")  # fmt: skip
        return float(msg.param_value)

    # -- the capability -----------------------------------------------------------------------------
    def _reset(self, seed: int = 0, obstacle_class: str = "trees", speedup: float = 1.0, **unknown: Any) -> None:
        """A simulated vehicle only: put it back at the start of scene (seed, class), armed, hovering."""
        from dlrobo_airrobot.vehicle import CLASSES  # noqa: PLC0415

        if unknown:
            raise BadInputError(f"airrobot reset: unknown scene key(s) {', '.join(sorted(unknown))}")
        if obstacle_class not in CLASSES:
            raise BadInputError(f"unknown obstacle class {obstacle_class!r}; choose from {', '.join(CLASSES)}")
        self.set_param("SIM_CLASS", CLASSES.index(obstacle_class))
        self.set_param("SIM_SEED", int(seed))
        self.set_param("SIM_SPEEDUP", float(speedup))
        self.set_param("SIM_RESET", 1)
        self.take_off()

    def take_off(self) -> None:
        """GUIDED, armed, and taken off to hover where it is."""
        self._command(176, 1, GUIDED)  # MAV_CMD_DO_SET_MODE, custom mode GUIDED
        self._command(400, 1)  # arm
        state = self._fresh_state()
        self._command(22, 0, 0, 0, 0, 0, 0, float(-state.position_ned[2]))  # take off to the current altitude

    def _fresh_state(self) -> VehicleState:
        since = time.monotonic()
        while self._state.timestamp < since:
            self._await("LOCAL_POSITION_NED", 5.0)
        return self._state

    def _vehicle_state(self) -> VehicleState:
        return self._fresh_state()

    def _send(self, command: Any) -> None:
        if not isinstance(command, PositionTarget):
            super()._send(command)
        self.link.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 0x0DFC, command.north, command.east, command.down, 0, 0, 0, 0, 0, 0, command.yaw, 0
        )  # MAV_FRAME_LOCAL_NED, position only

    def fly_to(self, target: PositionTarget, tolerance_m: float = 0.25, timeout_s: float = 60.0) -> VehicleState:
        """Send a position target (again each second: a datagram may be lost) and wait until the vehicle
        holds it; a refused target, a vehicle that left GUIDED or the timeout is a LinkError."""
        self._texts.clear()
        sent = self.act(target)
        goal = np.array([sent.north, sent.east, sent.down])
        start = last = time.monotonic()
        while time.monotonic() < start + timeout_s:
            state = self._fresh_state()
            refused = [t for t in self._texts if t.startswith("Fence")]
            if refused:
                raise LinkError(f"the vehicle refused the target {goal.round(2).tolist()}: {refused[0]}")
            if self._mode != GUIDED:
                why = f" ({self._texts[-1]})" if self._texts else ""
                raise LinkError(
                    f"the vehicle left GUIDED for {MODES.get(self._mode, self._mode)}{why}; the flight stopped"
                )
            if np.linalg.norm(state.position_ned - goal) < tolerance_m and np.linalg.norm(state.velocity_ned) < 0.2:
                return state
            if time.monotonic() - last > RETRY_S:
                self._send(sent)
                last = time.monotonic()
        raise LinkError(f"the vehicle did not reach {goal.round(2).tolist()} within {timeout_s:.0f} s")

    def experimenter(self) -> SimulatedFlight | None:
        """The simulator's experimenter (collisions, ground truth) where the vehicle is a simulation that
        publishes SIM_COLLIDED; None for a real vehicle."""
        if self._simulated is None:
            self._require("experimenter")
            try:
                self.param("SIM_COLLIDED")
                self._simulated = True
            except LinkError:
                self._simulated = False
        return SimulatedFlight(self) if self._simulated else None

    def _capture_image(self, ground_truth: bool = False) -> np.ndarray:
        for _ in range(4):
            image = self._fetch_image(ground_truth)
            if image is not None:
                return image
            self.image_retries += 1
        raise LinkError("no complete camera frame from the vehicle after 4 requests")

    def _fetch_image(self, ground_truth: bool) -> np.ndarray | None:
        import cv2  # noqa: PLC0415

        kind = 4 if ground_truth else 0  # MAVLINK_DATA_STREAM_IMG_PGM / _JPEG
        self.link.mav.data_transmission_handshake_send(kind, 0, 0, 0, 0, 0, 90)  # a request: size 0
        first = not self._frames  # the first frame waits for the simulator's renderer to start
        try:
            head = self._await("DATA_TRANSMISSION_HANDSHAKE", FIRST_FRAME_S if first else 5.0,
                               accept=lambda msg: msg.size > 0 and msg.type == kind,
                               patience=FIRST_FRAME_S if first else LINK_LOST_S)  # fmt: skip
        except LinkLostError:
            raise
        except LinkError:
            return None  # lost on the link: asked again
        chunks: dict[int, bytes] = {}
        deadline = time.monotonic() + 5.0
        while len(chunks) < head.packets and time.monotonic() < deadline:
            msg = self._recv(0.2)
            if msg is not None and msg.get_type() == "ENCAPSULATED_DATA" and 0 <= msg.seqnr < head.packets:
                chunks[msg.seqnr] = bytes(msg.data)
        if len(chunks) < head.packets:
            return None
        blob = b"".join(chunks[i] for i in range(head.packets))[: head.size]
        flag = cv2.IMREAD_GRAYSCALE if kind else cv2.IMREAD_COLOR
        image = cv2.imdecode(np.frombuffer(blob, np.uint8), flag)
        if image is None or image.shape[:2] != (head.height, head.width):
            self.link_errors += 1
            return None
        self._frames += 1
        return image if kind else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class SimulatedFlight:
    """The experimenter of a simulated AirRobot (a dlrobo.capabilities FlightExperimenter), over MAVLink."""

    def __init__(self, backend: AirRobotBackend) -> None:
        self.backend = backend

    def collided(self) -> bool:
        """Whether the vehicle touched anything since the last reset (SIM_COLLIDED)."""
        return self.backend.param("SIM_COLLIDED") > 0.5

    def ground_truth(self) -> np.ndarray:
        """The obstacle segmentation of the current view (bool (H, W))."""
        self.backend._require("ground_truth", "mavlink_vehicle")
        return self.backend._capture_image(ground_truth=True) > 127
