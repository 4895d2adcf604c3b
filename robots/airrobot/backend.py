"""The AirRobot quadrotor behind MAVLink (vehicle simulator on loopback when no address is given).

The backend is a MAVLink ground station (pymavlink): it sends a GCS heartbeat, waits for the vehicle's,
switches it to GUIDED, arms and takes off, streams position targets (SET_POSITION_TARGET_LOCAL_NED,
position only) and fetches camera frames by the image transmission protocol. `address` (a pymavlink
connection string such as `udpout:10.0.0.7:14550`) reaches a real or remote vehicle; without one the
embedded default spawns `dlrobo_airrobot.vehicle` in its own process on a free loopback port.

Garbage on the link (bytes that fail MAVLink's CRC, foreign messages, truncated image chunks) never
breaks a flight: pymavlink drops bad frames, which are counted in `link_errors`, and an image with a
missing chunk is requested again (`image_retries`); a vehicle that stops answering is one clear error.
"""

from __future__ import annotations

import socket
import time
from types import MappingProxyType
from typing import Any

import numpy as np

from dlrobo.backend import Backend
from dlrobo.capabilities import Vehicle
from dlrobo.errors import BadInputError, DlroboError
from dlrobo.types import PositionTarget, VehicleState

GUIDED = 4
TIMEOUT_S = 20.0


class LinkError(DlroboError):
    """The vehicle does not answer over MAVLink."""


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

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.link: Any = None
        self._process: Any = None
        self._stop: Any = None
        self.link_errors = 0
        self.image_retries = 0
        self._frames = 0
        self._last_ping = 0.0
        self._state = VehicleState(np.zeros(3), np.zeros(3))
        self._simulated: bool | None = None

    # -- life cycle -------------------------------------------------------------------------------
    def _connect(self) -> None:
        from pymavlink import mavutil  # noqa: PLC0415

        address = self.options.get("address")
        if address is None:  # the embedded default: the simulator on loopback, in its own process
            import multiprocessing as mp  # noqa: PLC0415

            from dlrobo_airrobot.vehicle import run_vehicle  # noqa: PLC0415

            port = _free_udp_port()
            ctx = mp.get_context("spawn")
            self._stop = ctx.Event()
            self._process = ctx.Process(target=run_vehicle, args=(f"udpin:127.0.0.1:{port}", self._stop), daemon=True)
            self._process.start()
            address = f"udpout:127.0.0.1:{port}"
        try:
            self.link = mavutil.mavlink_connection(address, source_system=255, source_component=190,
                                                   dialect="ardupilotmega")  # fmt: skip
        except (OSError, ValueError) as exc:
            self._close()
            raise BadInputError(f"cannot open the MAVLink address {address!r}: {exc}") from None
        self._await("HEARTBEAT", TIMEOUT_S, accept=lambda m: m.get_srcSystem() != 255)

    def _close(self) -> None:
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
    def _ping(self) -> None:
        self.link.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        self._last_ping = time.monotonic()

    def _recv(self, timeout: float):
        if time.monotonic() - self._last_ping > 1.0:  # a ground station's heartbeat, at 1 Hz throughout
            self._ping()
        msg = self.link.recv_match(blocking=True, timeout=timeout)
        if msg is None:
            return None
        if msg.get_type() == "BAD_DATA":
            self.link_errors += 1
            return None
        if msg.get_type() == "LOCAL_POSITION_NED":
            self._state = VehicleState(
                np.array([msg.x, msg.y, msg.z], float),
                np.array([msg.vx, msg.vy, msg.vz], float),
                self._state.armed,
                time.monotonic(),
            )
        elif msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() != 255:
            armed = bool(msg.base_mode & 128)
            self._state = VehicleState(self._state.position_ned, self._state.velocity_ned, armed, self._state.timestamp)
        return msg

    def _await(self, kind: str, timeout: float, accept=lambda msg: True):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._process is not None and not self._process.is_alive():
                raise LinkError("the AirRobot simulator process died")
            msg = self._recv(0.1)
            if msg is not None and msg.get_type() == kind and accept(msg):
                return msg
        raise LinkError(f"no {kind} from the vehicle within {timeout:.0f} s (is it reachable over MAVLink?)")

    @property
    def _errors_on_link(self) -> int:
        return int(getattr(self.link.mav, "total_receive_errors", 0)) + self.link_errors

    def _command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.link.mav.command_long_send(1, 1, command, 0, *p)
        ack = self._await("COMMAND_ACK", 5.0, accept=lambda m: m.command == command)
        if ack.result != 0:
            raise LinkError(f"the vehicle refused command {command} (result {ack.result})")

    def set_param(self, name: str, value: float) -> None:
        self.link.mav.param_set_send(1, 1, name.encode(), float(value), 9)
        self._await("PARAM_VALUE", 5.0, accept=lambda m: m.param_id.rstrip("\0") == name)

    def param(self, name: str) -> float:
        self.link.mav.param_request_read_send(1, 1, name.encode(), -1)
        return float(self._await("PARAM_VALUE", 5.0, accept=lambda m: m.param_id.rstrip("\0") == name).param_value)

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
        """Send a position target and wait until the vehicle holds it (or the timeout)."""
        sent = self.act(target)
        goal = np.array([sent.north, sent.east, sent.down])
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self._fresh_state()
            if np.linalg.norm(state.position_ned - goal) < tolerance_m and np.linalg.norm(state.velocity_ned) < 0.2:
                return state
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
        try:  # the first frame waits for the simulator's renderer to start
            head = self._await("DATA_TRANSMISSION_HANDSHAKE", 5.0 if self._frames else 30.0,
                               accept=lambda msg: msg.size > 0 and msg.type == kind)  # fmt: skip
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
