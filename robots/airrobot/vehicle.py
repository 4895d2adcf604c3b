"""A MAVLink-speaking simulated AirRobot (a quadrotor with one forward camera), for the loopback default.

No pure-Python MAVLink vehicle simulator exists (ArduPilot SITL and PX4 SIH are native builds), so this
is one, speaking the subset of ArduPilot's dialect that a ground station needs (MAVLink 2, pymavlink):

- HEARTBEAT at 1 Hz (quadrotor, armed bit, custom modes GUIDED 4, BRAKE 17, LAND 9), SYS_STATUS at 1 Hz
  (the simulated sensors present, enabled and healthy; the geofence healthy while the vehicle is inside
  it; `errors_comm` the packets dropped), ATTITUDE and LOCAL_POSITION_NED at 10 Hz (REQUEST_DATA_STREAM /
  SET_MESSAGE_INTERVAL are acknowledged, the rates fixed), STATUSTEXT for events.
- COMMAND_LONG with COMMAND_ACK: 176 set mode, 400 arm / disarm, 22 take-off, 410 get home position.
- SET_POSITION_TARGET_LOCAL_NED in GUIDED (position fields; type_mask 0x0DFC); a target outside the
  geofence (FENCE_RADIUS metres from home, FENCE_ALT_MAX above the ground, while FENCE_ENABLE) is refused
  with a STATUSTEXT.
- The parameter protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, answered by PARAM_VALUE;
  a value outside a parameter's range is not taken). Simulation parameters as in SITL: SIM_SEED and
  SIM_CLASS pick the outdoor scene, SIM_RESET = 1 puts the vehicle back at its start in that scene
  (disarmed, landed), SIM_SPEEDUP runs physics faster than the wall clock; read-only SIM_COLLIDED (touched
  an obstacle since the reset), SIM_RX_BAD (datagrams with corrupt, truncated or unknown packets) and
  SIM_RX_REJECT (messages dropped for their signature).
- The ground-station failsafe as ArduCopter names it: while armed in flight, with FS_GCS_ENABLE set, no
  GCS HEARTBEAT for FS_GCS_TIMEOUT seconds (wall clock) brakes the vehicle to a hold (BRAKE); still none
  after as long again, it lands (LAND, 0.5 m/s) and disarms on touching down. Every enabled value holds
  then lands: return-to-launch is not modelled. A heartbeat during the hold ends the failsafe, the
  vehicle stays in BRAKE until a ground station sets a mode.
- MAVLink 2 signing (`dlrobo_airrobot.link`): with a key (`signing_key`, or SETUP_SIGNING, which once a
  key is set must itself be signed with it; an all-zero key turns signing off) the vehicle signs what it
  sends and drops every unsigned, wrongly signed or replayed message, counted in SIM_RX_REJECT.
- Images by the image transmission protocol: DATA_TRANSMISSION_HANDSHAKE (130) requests a frame and
  describes it, ENCAPSULATED_DATA (131) carries it in 253-byte chunks, sequence numbers from 0. Type JPEG
  is the onboard camera (320x240, rendered in SAPIEN at the vehicle's pose); type PGM is the simulator's
  ground truth (the obstacle segmentation as an 8-bit image), which a real vehicle does not have.

Physics: a point mass at 50 Hz whose GUIDED controller flies to the position target at up to 2.5 m/s
(4 m/s^2), yaw held at north. The vehicle is a sphere of radius `VEHICLE_RADIUS_M` (the AR100-B is about
1 m across); touching any part of any object (trunks, foliage, boxes) or the ground while armed in flight
latches SIM_COLLIDED (a LAND's touch-down is not a collision). Frames: world x forward (north), y left,
z up; NED x = north, y = east = -y, z = down = -z. `python -m dlrobo_airrobot` runs it on its own.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, replace

import numpy as np

from dlrobo_airrobot import link

VEHICLE_RADIUS_M = 0.5
PHYSICS_HZ = 50.0
MAX_SPEED_M_S, MAX_ACCEL_M_S2 = 2.5, 4.0
CAMERA_PITCH_RAD = -0.10  # the camera looks slightly down
#: the onboard camera as the task sees it (OutdoorWorld renders 320x240 with a 62 deg horizontal view)
CAMERA = {"width": 320, "height": 240, "fov_x_rad": math.radians(62.0), "pitch_rad": CAMERA_PITCH_RAD}
GUIDED, BRAKE, LAND = 4, 17, 9  # ArduCopter custom modes
LAND_SPEED_M_S = 0.5  # ArduCopter's LAND_SPEED default
IMAGE_PAYLOAD = 253
CLASSES = ("trees", "buildings", "poles", "fences", "series")  # SIM_CLASS: 0..3 the dataset's, 4 Fig. 4.8's course
#: parameter -> (default, lowest, highest); a PARAM_SET outside the range is not taken
PARAMS = {
    "SIM_SEED": (0.0, 0.0, 2.0**24), "SIM_CLASS": (0.0, 0.0, len(CLASSES) - 1), "SIM_RESET": (0.0, 0.0, 1.0),
    "SIM_SPEEDUP": (1.0, 0.1, 100.0), "SIM_COLLIDED": (0.0, 0.0, 1.0), "SIM_RX_BAD": (0.0, 0.0, 2.0**24),
    "SIM_RX_REJECT": (0.0, 0.0, 2.0**24), "FS_GCS_ENABLE": (1.0, 0.0, 7.0), "FS_GCS_TIMEOUT": (5.0, 0.5, 120.0),
    "FENCE_ENABLE": (1.0, 0.0, 1.0), "FENCE_RADIUS": (60.0, 5.0, 10_000.0), "FENCE_ALT_MAX": (20.0, 2.0, 1000.0),
}  # fmt: skip
#: SYS_STATUS: what the simulator models (MAV_SYS_STATUS_*); GEOFENCE is added while FENCE_ENABLE
SENSORS = ("SENSOR_3D_GYRO", "SENSOR_3D_ACCEL", "SENSOR_3D_MAG", "SENSOR_ABSOLUTE_PRESSURE", "SENSOR_GPS",
           "SENSOR_ANGULAR_RATE_CONTROL", "SENSOR_ATTITUDE_STABILIZATION", "SENSOR_YAW_POSITION",
           "SENSOR_Z_ALTITUDE_CONTROL", "SENSOR_XY_POSITION_CONTROL", "SENSOR_MOTOR_OUTPUTS", "AHRS",
           "SENSOR_BATTERY", "PREARM_CHECK")  # fmt: skip
READ_ONLY = frozenset({"SIM_COLLIDED", "SIM_RX_BAD", "SIM_RX_REJECT"})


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

    def __init__(self, address: str, signing_key: bytes | None = None) -> None:
        from pymavlink import mavutil  # noqa: PLC0415

        self.mavutil = mavutil
        self.link = link.connect(address, system=1, component=1)
        if signing_key is not None:
            link.sign(self.link, signing_key)
        self.counts = link.Counts()
        self.sensors = sum(getattr(mavutil.mavlink, f"MAV_SYS_STATUS_{name}") for name in SENSORS)
        self.params = {name: default for name, (default, _, _) in PARAMS.items()}
        self.world = None
        self.boot = time.monotonic()
        self.gcs_heard: float | None = None  # wall clock of the last ground-station heartbeat
        self.failsafe: str | None = None  # "hold" or "land" while the GCS failsafe acts
        self.failsafe_since = 0.0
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
        self.failsafe = None
        self.params["SIM_COLLIDED"] = 0.0

    def _step(self, dt: float) -> None:
        if not (self.armed and self.flying and self.target is not None):
            self.v[:] = 0.0
            return
        error = self.target - self.p
        desired = error * 1.2
        if self.mode == LAND:
            desired[2] = -LAND_SPEED_M_S
        speed = float(np.linalg.norm(desired))
        if speed > MAX_SPEED_M_S:
            desired *= MAX_SPEED_M_S / speed
        dv = desired - self.v
        step = MAX_ACCEL_M_S2 * dt
        if np.linalg.norm(dv) > step:
            dv *= step / np.linalg.norm(dv)
        self.v += dv
        self.p += self.v * dt
        landing = self.mode == LAND
        if landing and self.p[2] <= VEHICLE_RADIUS_M:  # touched down: a landing, not a collision
            self.p[2], self.v[:] = VEHICLE_RADIUS_M, 0.0
            self.armed = self.flying = False
            self.failsafe = None
            self._text("Landed, disarmed")
        if not self.params["SIM_COLLIDED"]:
            clearance = min([g.distance(self.p) for g in self.geometry] + ([] if landing else [self.p[2]]))
            if clearance < VEHICLE_RADIUS_M:
                self.params["SIM_COLLIDED"] = 1.0
                self._text(f"collision at {self.p[0]:.1f} {self.p[1]:.1f} {self.p[2]:.1f}")

    def _stopping_point(self) -> np.ndarray:
        speed = float(np.linalg.norm(self.v))
        return self.p + self.v * speed / (2 * MAX_ACCEL_M_S2)

    def _watch_gcs(self, now: float) -> None:
        """The GCS failsafe: no ground-station heartbeat for FS_GCS_TIMEOUT s -> hold; as long again -> land."""
        timeout = self.params["FS_GCS_TIMEOUT"]
        if not (self.params["FS_GCS_ENABLE"] and self.armed and self.flying and self.gcs_heard is not None):
            return
        if self.failsafe is None and now - self.gcs_heard > timeout:
            self.failsafe, self.failsafe_since = "hold", now
            self.mode, self.target = BRAKE, self._stopping_point()
            self._text(f"GCS Failsafe: no heartbeat for {timeout:g} s, holding", severity=2)
        elif self.failsafe == "hold" and now - self.failsafe_since > timeout:
            self.failsafe, self.mode = "land", LAND
            self.target = np.array([self.p[0], self.p[1], VEHICLE_RADIUS_M])
            self._text("GCS Failsafe: landing", severity=2)

    def _inside_fence(self, p: np.ndarray) -> str | None:
        """None where p is inside the geofence (or it is off), else why not."""
        if not self.params["FENCE_ENABLE"]:
            return None
        out = math.hypot(p[0] - self.home[0], p[1] - self.home[1])
        if out > self.params["FENCE_RADIUS"]:
            return f"{out:.0f} m out, FENCE_RADIUS {self.params['FENCE_RADIUS']:g}"
        if p[2] > self.params["FENCE_ALT_MAX"]:
            return f"{p[2]:.0f} m up, FENCE_ALT_MAX {self.params['FENCE_ALT_MAX']:g}"
        return None

    # -- MAVLink ----------------------------------------------------------------------------------
    def _ms(self) -> int:
        return int((time.monotonic() - self.boot) * 1000) & 0xFFFFFFFF

    def _text(self, text: str, severity: int = 6) -> None:
        self.link.mav.statustext_send(severity, text.encode()[:50])

    def _heartbeat(self) -> None:
        m = self.mavutil.mavlink
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        state = m.MAV_STATE_CRITICAL if self.failsafe else m.MAV_STATE_ACTIVE if self.armed else m.MAV_STATE_STANDBY
        self.link.mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, state)
        sensors = self.sensors | (m.MAV_SYS_STATUS_GEOFENCE if self.params["FENCE_ENABLE"] else 0)
        healthy = sensors & ~(m.MAV_SYS_STATUS_GEOFENCE if self._inside_fence(self.p) else 0)
        dropped = self.counts.bad + self.counts.rejected
        drop_rate = min(10_000, dropped * 10_000 // max(1, self.counts.datagrams))  # in 0.01 %
        self.link.mav.sys_status_send(sensors, sensors, healthy, 500, 12600, -1, 95, drop_rate, min(dropped, 65535),
                                      0, 0, 0, 0)  # fmt: skip

    def _telemetry(self) -> None:
        ned = (float(self.p[0]), float(-self.p[1]), float(-self.p[2]))
        vel = (float(self.v[0]), float(-self.v[1]), float(-self.v[2]))
        self.link.mav.local_position_ned_send(self._ms(), *ned, *vel)
        self.link.mav.attitude_send(self._ms(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _param_value(self, name: str) -> None:
        self.params["SIM_RX_BAD"], self.params["SIM_RX_REJECT"] = self.counts.bad, self.counts.rejected
        index = list(PARAMS).index(name)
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

    def _command(self, msg) -> None:
        m = self.mavutil.mavlink
        cmd = msg.command
        if cmd == m.MAV_CMD_DO_SET_MODE:
            ok = int(msg.param2) in (GUIDED, BRAKE, LAND)
            if ok:
                self._set_mode(int(msg.param2))
            self._ack(cmd, ok)
        elif cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 > 0.5
            self.flying = self.flying and self.armed
            self._ack(cmd, True)
        elif cmd == m.MAV_CMD_NAV_TAKEOFF:
            target = np.array([self.p[0], self.p[1], max(self.p[2], float(msg.param7))])
            ok = self.armed and self.mode == GUIDED and math.isfinite(msg.param7) and self._inside_fence(target) is None
            if ok:
                self.flying, self.target = True, target
            self._ack(cmd, ok)
        elif cmd == 410:  # MAV_CMD_GET_HOME_POSITION
            self._ack(cmd, True)
            self.link.mav.home_position_send(0, 0, 0, float(self.home[0]), float(-self.home[1]),
                                             float(-self.home[2]), [1, 0, 0, 0], 0, 0, 0)  # fmt: skip
        elif cmd in (m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAV_CMD_REQUEST_MESSAGE):
            self._ack(cmd, True)
        else:
            self._ack(cmd, False)

    def _set_mode(self, mode: int) -> None:
        self.mode = mode
        if mode == BRAKE and self.flying:
            self.target = self._stopping_point()
        elif mode == LAND and self.flying:
            self.target = np.array([self.p[0], self.p[1], VEHICLE_RADIUS_M])

    def _set_param(self, name: str, value: float) -> None:
        if name not in PARAMS:
            return
        _, lowest, highest = PARAMS[name]
        if name not in READ_ONLY and math.isfinite(value) and lowest <= value <= highest:
            self.params[name] = float(value)
            if name == "SIM_RESET" and value > 0.5:
                self.params["SIM_RESET"] = 0.0
                self._reset()
                self._text("reset")
        self._param_value(name)

    def _setup_signing(self, msg) -> None:
        """SETUP_SIGNING: reaches here unsigned only while no key is set (then anyone may set one, which is
        why MAVLink asks for it over a trusted link); an all-zero key turns signing off."""
        if msg.target_system not in (0, self.link.mav.srcSystem):
            return
        key = bytes(msg.secret_key)
        if any(key):
            link.sign(self.link, key, initial_timestamp=int(msg.initial_timestamp))
            self._text("signing key set")
        else:
            self.link.disable_signing()
            self._text("signing disabled")

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == self.mavutil.mavlink.MAV_TYPE_GCS:
                self.gcs_heard = time.monotonic()
                if self.failsafe == "hold":
                    self.failsafe = None
                    self._text("GCS link regained, holding in BRAKE")
        elif kind == "COMMAND_LONG":
            self._command(msg)
        elif kind == "SET_MODE":
            if msg.custom_mode in (GUIDED, BRAKE, LAND):
                self._set_mode(int(msg.custom_mode))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            target = np.array([msg.x, -msg.y, -msg.z], float)
            if self.armed and self.flying and self.mode == GUIDED and np.isfinite(target).all():
                outside = self._inside_fence(target)
                if outside is None:
                    self.target = target
                else:
                    self._text(f"Fence: target refused, {outside}", severity=4)
        elif kind == "PARAM_REQUEST_LIST":
            for name in PARAMS:
                self._param_value(name)
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET"):
            name = msg.param_id.rstrip("\0") if isinstance(msg.param_id, str) else msg.param_id
            if kind == "PARAM_SET":
                self._set_param(name, msg.param_value)
            elif name in self.params:
                self._param_value(name)
        elif kind == "SETUP_SIGNING":
            self._setup_signing(msg)
        elif kind == "DATA_TRANSMISSION_HANDSHAKE" and msg.size == 0:  # a request
            self._image(int(msg.type))

    def serve(self, stop=None, parent: int | None = None) -> None:
        """Run until `stop` is set or, when `parent` is given, that process is gone (no orphan vehicles)."""
        dt = 1.0 / PHYSICS_HZ
        next_tick = time.monotonic()
        last_beat, last_tele, sim_time = 0.0, 0.0, 0.0
        while (stop is None or not stop.is_set()) and (parent is None or os.getppid() == parent):
            link.drain(self.link, self._handle, self.counts)
            now = time.monotonic()
            self._watch_gcs(now)
            self._step(dt)
            sim_time += dt
            if now - last_beat >= 1.0:  # heartbeats keep wall-clock time
                link.keep_time(self.link)
                self._heartbeat()
                last_beat = now
            if sim_time - last_tele >= 0.1:
                self._telemetry()
                last_tele = sim_time
            next_tick += dt / max(0.1, self.params["SIM_SPEEDUP"])
            pause = next_tick - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            else:
                next_tick = time.monotonic()


def run_vehicle(address: str, stop=None, signing_key: bytes | None = None) -> None:
    """Entry point of the simulator process (it stops with its parent)."""
    Vehicle(address, signing_key).serve(stop, parent=os.getppid())
