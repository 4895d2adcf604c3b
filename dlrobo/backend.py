"""The Backend contract: something a task runs on (a simulated robot, a vehicle, a compute target).

A backend declares its kind, capabilities and limits as class attributes, readable before anything is
connected; `connect()` / `close()` (or a `with` block) bracket its use; `act(command)` returns the command
actually sent after safety clipping. Heavy imports (SAPIEN, pymavlink) belong in `_connect`, never at
module import, so that discovery stays fast.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar, Self

from dlrobo.errors import BadInputError, NotBuiltError, NotConnectedError
from dlrobo.types import EndEffectorState, GraspCommand, GraspOutcome, RGBDFrame, VehicleState

if TYPE_CHECKING:  # scipy loads only where spiking networks are used
    from dlrobo.spiking import SpikingNetwork, SpikingRun

#: The capabilities the first-party tasks know. A third-party backend may declare others.
CAPABILITIES: Mapping[str, str] = MappingProxyType(
    {
        "rgbd_camera": "registered colour + depth frames (capture_rgbd)",
        "parallel_gripper": "executes a GraspCommand with a parallel-jaw gripper (grasp) and reports the outcome",
        "force_control": "act(EndEffectorWrench) for one control period; end_effector_state(); reset(**scene)",
        "mavlink_vehicle": "a vehicle reached over MAVLink (position targets, camera frames)",
        "spiking_compute": "runs spiking networks (integrate-and-fire neurons)",
    }
)


class Backend:
    """Base class of every backend. Subclasses set the class attributes and override the `_` hooks."""

    #: The registry key (entry-point name, the `--robot` / `--compute` value), set on each instance.
    name: str = ""
    #: What sort of thing this is: "manipulator", "aerial_vehicle", "compute", ...
    kind: ClassVar[str] = ""
    capabilities: ClassVar[frozenset[str]] = frozenset()
    #: Safety limits that `act` clips to (e.g. force_limit_n, gripper_max_opening_m).
    limits: ClassVar[Mapping[str, float]] = MappingProxyType({})
    summary: ClassVar[str] = ""

    def __init__(self, **options: Any) -> None:
        self.options = options
        self._connected = False

    # -- life cycle -------------------------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        """Start or reach the robot; a second call is a no-op."""
        if not self._connected:
            self._connect()
            self._connected = True

    def close(self) -> None:
        """Release everything `connect` took; safe to call twice or before `connect`."""
        if self._connected:
            self._connected = False
            self._close()

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- use --------------------------------------------------------------------------------------
    def act(self, command: Any) -> Any:
        """Send `command` after safety clipping; returns the command actually sent."""
        self._require("act")
        clip = getattr(command, "clipped", None)
        if clip is None:
            raise BadInputError(f"{type(command).__name__} is not a command {self.name or 'a backend'} takes")
        sent = clip(self.limits)
        self._send(sent)
        return sent

    def grasp(self, command: GraspCommand) -> GraspOutcome:
        """Execute a parallel-jaw grasp (needs `parallel_gripper`) and report whether the object is held."""
        self._require("grasp", "parallel_gripper")
        return self._grasp(command.clipped(self.limits))

    def reset(self, **scene: Any) -> None:
        """Set the robot's world up anew from a task-specific scene description (e.g. the item to cut)."""
        self._require("reset")
        self._reset(**scene)

    def end_effector_state(self) -> EndEffectorState:
        """Pose, velocity and force at the end effector (needs `force_control`)."""
        self._require("end_effector_state", "force_control")
        return self._end_effector_state()

    def capture_rgbd(self) -> RGBDFrame:
        """One registered colour + depth frame (needs the `rgbd_camera` capability)."""
        self._require("capture_rgbd", "rgbd_camera")
        return self._capture_rgbd()

    def capture_image(self) -> Any:
        """One colour frame (H, W, 3) uint8 from a vehicle's camera (needs `mavlink_vehicle`)."""
        self._require("capture_image", "mavlink_vehicle")
        return self._capture_image()

    def vehicle_state(self) -> VehicleState:
        """The vehicle's newest position and velocity (needs `mavlink_vehicle`)."""
        self._require("vehicle_state", "mavlink_vehicle")
        return self._vehicle_state()

    def run_spiking(self, network: SpikingNetwork, axon_rates: Any, ticks: int, **options: Any) -> SpikingRun:
        """Run a spiking network for `ticks` with rate-coded inputs (needs `spiking_compute`).

        Options: `record` (neuron indices whose potentials and spikes are traced), `count_from` (first
        tick of the spike-count read-out window).
        """
        self._require("run_spiking", "spiking_compute")
        return self._run_spiking(network, axon_rates, ticks, **options)

    def _require(self, what: str, capability: str | None = None) -> None:
        label = self.name or type(self).__name__
        if capability is not None and capability not in self.capabilities:
            raise BadInputError(f"backend {label} has no {capability} capability, so it cannot {what}")
        if not self._connected:
            raise NotConnectedError(f"backend {label} is not connected. Run `.connect()` first (or use `with`).")

    # -- hooks for subclasses ---------------------------------------------------------------------
    def _connect(self) -> None:
        """Override: bring the robot up."""

    def _close(self) -> None:
        """Override: release what `_connect` took."""

    def _send(self, command: Any) -> None:
        raise NotBuiltError(f"backend {self.name or type(self).__name__}: {type(command).__name__} is not built yet")

    def _grasp(self, command: GraspCommand) -> GraspOutcome:
        raise NotBuiltError(f"backend {self.name or type(self).__name__}: grasp execution is not built yet")

    def _reset(self, **scene: Any) -> None:
        raise NotBuiltError(f"backend {self.name or type(self).__name__}: reset is not built")

    def _end_effector_state(self) -> EndEffectorState:
        raise NotBuiltError(f"backend {self.name or type(self).__name__}: end_effector_state is not built")

    def _capture_rgbd(self) -> RGBDFrame:
        raise NotBuiltError(f"backend {self.name or type(self).__name__}: capture_rgbd is not built yet")

    def _capture_image(self) -> Any:
        raise NotBuiltError(f"backend {self.name or type(self).__name__}: capture_image is not built yet")

    def _vehicle_state(self) -> VehicleState:
        raise NotBuiltError(f"backend {self.name or type(self).__name__}: vehicle_state is not built yet")

    def _run_spiking(self, network: SpikingNetwork, axon_rates: Any, ticks: int, **options: Any) -> SpikingRun:
        raise NotBuiltError(f"backend {self.name or type(self).__name__}: run_spiking is not built yet")
