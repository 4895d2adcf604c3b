"""A MAVLink-speaking simulated AirRobot (a quadrotor with one forward camera), for the loopback default.

No pure-Python MAVLink vehicle simulator exists (ArduPilot SITL and PX4 SIH are native builds), so this
is one, speaking the subset of ArduPilot's dialect that a ground station needs (MAVLink 2, pymavlink):

- HEARTBEAT at 1 Hz (quadrotor, armed bit, GUIDED = custom mode 4), SYS_STATUS at 1 Hz, ATTITUDE and
  LOCAL_POSITION_NED at 10 Hz (REQUEST_DATA_STREAM / SET_MESSAGE_INTERVAL are acknowledged, the rates
  fixed), STATUSTEXT for events.
- COMMAND_LONG with COMMAND_ACK: 176 set mode, 400 arm / disarm, 22 take-off, 410 get home position.
- SET_POSITION_TARGET_LOCAL_NED in GUIDED (position fields; type_mask 0x0DFC).
- The parameter protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, answered by PARAM_VALUE).
  Simulation parameters as in SITL: SIM_SEED and SIM_CLASS pick the outdoor scene, SIM_RESET = 1 puts the
  vehicle back at its start in that scene (disarmed, landed), SIM_SPEEDUP runs physics faster than the
  wall clock, SIM_COLLIDED (read-only) says whether the vehicle has touched an obstacle since the reset.
- Images by the image transmission protocol: DATA_TRANSMISSION_HANDSHAKE (130) requests a frame and
  describes it, ENCAPSULATED_DATA (131) carries it in 253-byte chunks, sequence numbers from 0. Type JPEG
  is the onboard camera (320x240, rendered in SAPIEN at the vehicle's pose); type PGM is the simulator's
  ground truth (the obstacle segmentation as an 8-bit image), which a real vehicle does not have.

Physics: a point mass at 50 Hz whose GUIDED controller flies to the position target at up to 2.5 m/s
(4 m/s^2), yaw held at north. The vehicle is a sphere of radius `VEHICLE_RADIUS_M` (the AR100-B is about
1 m across); touching any part of any object (trunks, foliage, boxes) or the ground while armed in flight
latches SIM_COLLIDED. Frames: world x forward (north), y left, z up; NED x = north, y = east = -y,
z = down = -z.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, replace

import numpy as np

VEHICLE_RADIUS_M = 0.5
PHYSICS_HZ = 50.0
MAX_SPEED_M_S, MAX_ACCEL_M_S2 = 2.5, 4.0
CAMERA_PITCH_RAD = -0.10  # the camera looks slightly down
#: the onboard camera as the task sees it (OutdoorWorld renders 320x240 with a 62 deg horizontal view)
CAMERA = {"width": 320, "height": 240, "fov_x_rad": math.radians(62.0), "pitch_rad": CAMERA_PITCH_RAD}
GUIDED = 4  # ArduCopter custom mode
IMAGE_PAYLOAD = 253
CLASSES = ("trees", "buildings", "poles", "fences", "series")  # SIM_CLASS: 0..3 the dataset's, 4 Fig. 4.8's course
PARAMS = ("SIM_SEED", "SIM_CLASS", "SIM_RESET", "SIM_SPEEDUP", "SIM_COLLIDED")


@dataclass(frozen=True)
class Primitive:
    kind: str  # "cylinder" (vertical, from z0 up by height), "box" (centre, half sizes, yaw), "sphere"
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0

    def distance(self, p: np.ndarray) -> float:
        """Distance (m) from point p to the primitive's surface (0 inside)."""
        c = np.asarray(self.centre, float)
        if self.kind == "sphere":
            return max(0.0, float(np.linalg.norm(p - c)) - self.size[0])
        if self.kind == "cylinder":
            radial = max(0.0, math.hypot(p[0] - c[0], p[1] - c[1]) - self.size[0])
            below, above = c[2] - p[2], p[2] - (c[2] + self.size[2])
            return math.hypot(radial, max(0.0, below, above))
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        d = p - c
        local = np.array([cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1], d[2]])
        out = np.maximum(np.abs(local) - np.asarray(self.size), 0.0)
        return float(np.linalg.norm(out))


def primitives(scene) -> list[Primitive]:
    """The collision geometry of an OutdoorScene (every part of every object)."""
    out = []
    for thing in scene.things:
        for part in thing.parts:
            out.append(Primitive(part.shape, tuple(part.position), tuple(part.size), float(part.yaw)))
    return out


def sample(seed: int, obstacle_class: str):
    """The flight scene for a seed: the dataset's outdoor scene (obstacles 2-10 m ahead), or for "series"
    the fence-then-pole course of Fig. 4.8; the vehicle at its camera's position, heading north (+x)."""
    from dlrobo_sapien.outdoor import sample_scene, sample_series  # noqa: PLC0415

    rng = np.random.default_rng([seed, CLASSES.index(obstacle_class), 7])
    scene = sample_series(rng) if obstacle_class == "series" else sample_scene(rng, obstacle_class)
    return replace(scene, camera_eye=(0.0, 0.0, float(scene.camera_eye[2])))


class Vehicle:
    """The simulated AirRobot and its MAVLink endpoint (`serve` runs until the process is stopped)."""

    def __init__(self, address: str) -> None:
        from pymavlink import mavutil  # noqa: PLC0415

        self.mavutil = mavutil
        self.link = mavutil.mavlink_connection(address, source_system=1, source_component=1, dialect="ardupilotmega")
        self.params = {"SIM_SEED": 0.0, "SIM_CLASS": 0.0, "SIM_RESET": 0.0, "SIM_SPEEDUP": 1.0, "SIM_COLLIDED": 0.0}
        self.world = None
        self.boot = time.monotonic()
        self._reset()

    # -- state ------------------------------------------------------------------------------------
    def _reset(self) -> None:
        cls = CLASSES[int(self.params["SIM_CLASS"]) % len(CLASSES)]
        self.scene = sample(int(self.params["SIM_SEED"]), cls)
        self.geometry = primitives(self.scene)
        self.home = np.array(self.scene.camera_eye, float)
        self.p, self.v = self.home.copy(), np.zeros(3)
        self.target: np.ndarray | None = None
        self.armed, self.mode, self.flying = False, 0, False
        self.params["SIM_COLLIDED"] = 0.0

    def _step(self, dt: float) -> None:
        if not (self.armed and self.flying and self.target is not None):
            self.v[:] = 0.0
            return
        error = self.target - self.p
        desired = error * 1.2
        speed = float(np.linalg.norm(desired))
        if speed > MAX_SPEED_M_S:
            desired *= MAX_SPEED_M_S / speed
        dv = desired - self.v
        step = MAX_ACCEL_M_S2 * dt
        if np.linalg.norm(dv) > step:
            dv *= step / np.linalg.norm(dv)
        self.v += dv
        self.p += self.v * dt
        if not self.params["SIM_COLLIDED"]:
            clearance = min([g.distance(self.p) for g in self.geometry] + [self.p[2]])
            if clearance < VEHICLE_RADIUS_M:
                self.params["SIM_COLLIDED"] = 1.0
                self._text(f"collision at {self.p[0]:.1f} {self.p[1]:.1f} {self.p[2]:.1f}")

    # -- MAVLink ----------------------------------------------------------------------------------
    def _ms(self) -> int:
        return int((time.monotonic() - self.boot) * 1000) & 0xFFFFFFFF

    def _text(self, text: str) -> None:
        self.link.mav.statustext_send(6, text.encode()[:50])

    def _heartbeat(self) -> None:
        m = self.mavutil.mavlink
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        state = m.MAV_STATE_ACTIVE if self.armed else m.MAV_STATE_STANDBY
        self.link.mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, state)
        self.link.mav.sys_status_send(0, 0, 0, 500, 12600, -1, 95, 0, 0, 0, 0, 0, 0)

    def _telemetry(self) -> None:
        ned = (float(self.p[0]), float(-self.p[1]), float(-self.p[2]))
        vel = (float(self.v[0]), float(-self.v[1]), float(-self.v[2]))
        self.link.mav.local_position_ned_send(self._ms(), *ned, *vel)
        self.link.mav.attitude_send(self._ms(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _param_value(self, name: str) -> None:
        index = PARAMS.index(name)
        self.link.mav.param_value_send(name.encode(), float(self.params[name]), 9, len(PARAMS), index)

    def _ack(self, command: int, ok: bool) -> None:
        m = self.mavutil.mavlink
        self.link.mav.command_ack_send(command, m.MAV_RESULT_ACCEPTED if ok else m.MAV_RESULT_DENIED)

    def _image(self, kind: int) -> None:
        import cv2  # noqa: PLC0415

        eye = self.p.copy()
        target = eye + np.array([math.cos(CAMERA_PITCH_RAD), 0.0, math.sin(CAMERA_PITCH_RAD)])
        if self.world is None:
            from dlrobo_sapien.outdoor import OutdoorWorld  # noqa: PLC0415

            self.world = OutdoorWorld()
        frame = self.world.render(replace(self.scene, camera_eye=tuple(eye), camera_target=tuple(target)))
        m = self.mavutil.mavlink
        if kind == m.MAVLINK_DATA_STREAM_IMG_PGM:
            ok, data = cv2.imencode(".pgm", frame.obstacle.astype(np.uint8) * 255)
        else:
            kind = m.MAVLINK_DATA_STREAM_IMG_JPEG
            ok, data = cv2.imencode(".jpg", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 92])
        blob = data.tobytes()
        packets = (len(blob) + IMAGE_PAYLOAD - 1) // IMAGE_PAYLOAD
        h, w = frame.obstacle.shape
        self.link.mav.data_transmission_handshake_send(kind, len(blob), w, h, packets, IMAGE_PAYLOAD, 92)
        for seq in range(packets):
            chunk = blob[seq * IMAGE_PAYLOAD : (seq + 1) * IMAGE_PAYLOAD]
            self.link.mav.encapsulated_data_send(seq, list(chunk.ljust(IMAGE_PAYLOAD, b"\0")))
            if seq % 16 == 15:
                time.sleep(0.001)  # do not overrun the peer's socket buffer

    def _handle(self, msg) -> None:
        m = self.mavutil.mavlink
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            cmd = msg.command
            if cmd == m.MAV_CMD_DO_SET_MODE:
                self.mode = int(msg.param2)
                self._ack(cmd, True)
            elif cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = msg.param1 > 0.5
                self.flying = self.flying and self.armed
                self._ack(cmd, True)
            elif cmd == m.MAV_CMD_NAV_TAKEOFF:
                ok = self.armed and self.mode == GUIDED
                if ok:
                    self.flying = True
                    self.target = np.array([self.p[0], self.p[1], max(self.p[2], float(msg.param7))])
                self._ack(cmd, ok)
            elif cmd == 410:  # MAV_CMD_GET_HOME_POSITION
                self._ack(cmd, True)
                self.link.mav.home_position_send(0, 0, 0, float(self.home[0]), float(-self.home[1]),
                                                 float(-self.home[2]), [1, 0, 0, 0], 0, 0, 0)  # fmt: skip
            elif cmd in (m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAV_CMD_REQUEST_MESSAGE):
                self._ack(cmd, True)
            else:
                self._ack(cmd, False)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            target = np.array([msg.x, -msg.y, -msg.z], float)
            if self.armed and self.flying and self.mode == GUIDED and np.isfinite(target).all():
                self.target = target
        elif kind == "PARAM_REQUEST_LIST":
            for name in PARAMS:
                self._param_value(name)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id.rstrip("\0") if isinstance(msg.param_id, str) else msg.param_id
            if name in self.params:
                self._param_value(name)
        elif kind == "PARAM_SET":
            name = msg.param_id.rstrip("\0")
            if name in self.params and name != "SIM_COLLIDED" and math.isfinite(msg.param_value):
                self.params[name] = float(msg.param_value)
                if name == "SIM_RESET" and msg.param_value > 0.5:
                    self.params["SIM_RESET"] = 0.0
                    self._reset()
                    self._text("reset")
            if name in self.params:
                self._param_value(name)
        elif kind == "DATA_TRANSMISSION_HANDSHAKE" and msg.size == 0:  # a request
            self._image(int(msg.type))

    def serve(self, stop=None, parent: int | None = None) -> None:
        """Run until `stop` is set or, when `parent` is given, that process is gone (no orphan vehicles)."""
        dt = 1.0 / PHYSICS_HZ
        next_tick = time.monotonic()
        last_beat, last_tele, sim_time = 0.0, 0.0, 0.0
        while (stop is None or not stop.is_set()) and (parent is None or os.getppid() == parent):
            while True:
                msg = self.link.recv_match(blocking=False)
                if msg is None:
                    break
                if msg.get_type() != "BAD_DATA":
                    self._handle(msg)
            self._step(dt)
            sim_time += dt
            if time.monotonic() - last_beat >= 1.0:  # heartbeats keep wall-clock time
                self._heartbeat()
                last_beat = time.monotonic()
            if sim_time - last_tele >= 0.1:
                self._telemetry()
                last_tele = sim_time
            next_tick += dt / max(0.1, self.params["SIM_SPEEDUP"])
            pause = next_tick - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            else:
                next_tick = time.monotonic()


def run_vehicle(address: str, stop=None) -> None:
    """Entry point of the simulator process (it stops with its parent)."""
    Vehicle(address).serve(stop, parent=os.getppid())
