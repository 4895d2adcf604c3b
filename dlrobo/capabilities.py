"""What a backend can do, as small typed protocols, and the experimenter roles only a simulator fills.

A backend declares its capability names (`capabilities = frozenset({...})`) and implements the protocol
of each: `CAPABILITY_PROTOCOLS` maps a name to its protocol. A first-party backend subclasses the
protocol, which gives it the public method (checks, clipping) over a `_hook`; a third-party one may
just as well implement the public method itself: the protocols are checked structurally.

What a real robot cannot do by itself (place or clear an object, list the objects on the shelf, judge
whether a grasp held, say how deep an item is cut, whether a vehicle touched something, the ground
truth) is the experimenter's. A simulated backend offers an experimenter object from `experimenter()`;
a real one returns None, and the task asks the person at the keyboard (`dlrobo.experimenter`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from dlrobo.types import (
    CutProgress,
    EndEffectorState,
    GraspCommand,
    GraspOutcome,
    PositionTarget,
    RGBDFrame,
    VehicleState,
)

if TYPE_CHECKING:  # scipy loads only where spiking networks are used
    from dlrobo.spiking import SpikingNetwork, SpikingRun


class _Checked(Protocol):
    def _require(self, what: str, capability: str | None = None) -> None: ...


# -- capabilities: what the robot itself does --------------------------------------------------------
@runtime_checkable
class RGBDCamera(Protocol):
    """`rgbd_camera`: registered colour + depth frames, with the camera's intrinsics and pose in each."""

    def capture_rgbd(self: Any) -> RGBDFrame:
        """One registered colour + depth frame (depth in metres, NaN where the sensor saw nothing)."""
        self._require("capture_rgbd", "rgbd_camera")
        return self._capture_rgbd()


@runtime_checkable
class ColourCamera(Protocol):
    """`colour_camera`: colour frames (H, W, 3) uint8."""

    def capture_image(self: Any) -> np.ndarray:
        self._require("capture_image", "colour_camera")
        return self._capture_image()


@runtime_checkable
class Grasper(Protocol):
    """`parallel_gripper`: a parallel-jaw gripper with named settings that executes GraspCommands.

    `gripper_settings`: setting name -> (largest opening, closed width) in metres; the first is the
    default. `select_gripper(name)` switches (on Baxter, the finger slots the experimenter mounts)."""

    gripper_settings: ClassVar[Mapping[str, tuple[float, float]]]

    def select_gripper(self: Any, setting: str) -> None:
        from dlrobo.errors import BadInputError  # noqa: PLC0415

        if setting not in self.gripper_settings:
            raise BadInputError(f"unknown gripper setting {setting!r}; choose from {', '.join(self.gripper_settings)}")
        self._select_gripper(setting)

    def grasp(self: Any, command: GraspCommand) -> GraspOutcome:
        """Execute a grasp: pre-grasp, along the approach, close, lift, hold. The outcome says what the
        robot itself knows (unreachable, collision); whether the object is held is the experimenter's."""
        self._require("grasp", "parallel_gripper")
        return self._grasp(command.clipped(self.limits))


@runtime_checkable
class ForceArm(Protocol):
    """`force_control`: `act(EndEffectorWrench)` for one control period (`limits["control_period_s"]`),
    `end_effector_state()`, `reset(**scene)` for a new item at the tool."""

    def act(self, command: Any) -> Any: ...

    def reset(self, **scene: Any) -> None: ...

    def end_effector_state(self: Any) -> EndEffectorState:
        """Pose, velocity and force at the end effector."""
        self._require("end_effector_state", "force_control")
        return self._end_effector_state()


@runtime_checkable
class Vehicle(Protocol):
    """`mavlink_vehicle`: a vehicle reached over MAVLink: its camera, its state, position targets.

    `camera_model`: the camera's intrinsics and mounting (a mapping of CameraModel's fields);
    `link_errors`, `image_retries`: counts of bad frames dropped and of camera images asked for again;
    `signed`: whether the link signs and checks MAVLink 2 signatures, `signature_drops`: messages dropped
    for a missing, wrong or replayed signature."""

    camera_model: ClassVar[Mapping[str, float]]
    link_errors: int
    image_retries: int
    signed: bool
    signature_drops: int

    def reset(self, **scene: Any) -> None: ...

    def capture_image(self: Any) -> np.ndarray:
        """One colour frame (H, W, 3) uint8 from the vehicle's camera."""
        self._require("capture_image", "mavlink_vehicle")
        return self._capture_image()

    def vehicle_state(self: Any) -> VehicleState:
        """The vehicle's newest position and velocity."""
        self._require("vehicle_state", "mavlink_vehicle")
        return self._vehicle_state()

    def fly_to(self, target: PositionTarget) -> VehicleState: ...


@runtime_checkable
class SpikingCompute(Protocol):
    """`spiking_compute`: runs spiking networks (integrate-and-fire neurons)."""

    def run_spiking(self: Any, network: SpikingNetwork, axon_rates: Any, ticks: int, **options: Any) -> SpikingRun:
        """Run `network` for `ticks` with rate-coded inputs. Options: `record` (neuron indices whose
        potentials and spikes are traced), `count_from` (first tick of the spike-count read-out window)."""
        self._require("run_spiking", "spiking_compute")
        return self._run_spiking(network, axon_rates, ticks, **options)


CAPABILITY_PROTOCOLS: Mapping[str, type] = {
    "rgbd_camera": RGBDCamera,
    "colour_camera": ColourCamera,
    "parallel_gripper": Grasper,
    "force_control": ForceArm,
    "mavlink_vehicle": Vehicle,
    "spiking_compute": SpikingCompute,
}


# -- experimenter roles: what only a simulator (or a person) does --------------------------------------
@runtime_checkable
class TabletopExperimenter(Protocol):
    """Places and clears objects at the robot's table and judges grasps (sec. 2.8's experimenters).

    Objects are dicts with `object_id`, `category`, `name`. Placements are offsets (m) from the
    workspace centre and a yaw (rad); `seed` draws the sensor noise of the frames that follow."""

    def catalogue(self) -> list[dict[str, Any]]: ...

    def place(self, object_id: int, x: float, y: float, yaw: float, seed: int = 0) -> None: ...

    def clear(self) -> None: ...

    def viable(self, commands: Iterable[GraspCommand], setting: str) -> bool:
        """Whether the placement has a viable grasp: the experimenter tries the given hand-chosen grasps
        (robot base frame) with the gripper setting, or just looks."""
        ...

    def setting_for(self, object_id: int, tries: Mapping[str, Iterable[GraspCommand]]) -> str:
        """The gripper setting to pre-select for an object (Fig. 2.10), given hand-chosen grasps per setting."""
        ...

    def judge(self, outcome: GraspOutcome) -> str:
        """The trial's cause: "held" or "dropped" (or the robot's own "unreachable" / "collision")."""
        ...


@runtime_checkable
class DatasetExperimenter(Protocol):
    """A labelling rig's experimenter: places objects, stages the table and light, moves the camera (table
    frame), knows the exact depth of the last frame and what its object set holds."""

    def catalogue(self) -> list[dict[str, Any]]: ...

    def describe(self) -> dict[str, Any]: ...

    def stage(self, seed: int, clutter: int = 0) -> None: ...

    def place(self, object_id: int, x: float, y: float, yaw: float, seed: int = 0) -> None: ...

    def clear(self) -> None: ...

    def look(self, eye: Any, target: Any = (0.0, 0.0, 0.0)) -> None: ...

    def exact_depth(self) -> np.ndarray: ...

    def judge(self, outcome: GraspOutcome) -> str: ...


@runtime_checkable
class SceneExperimenter(Protocol):
    """A simulated camera's experimenter: the obstacle ground truth and the staged scene's facts."""

    def ground_truth(self) -> np.ndarray: ...

    def scene_facts(self) -> dict[str, float]: ...


@runtime_checkable
class CuttingExperimenter(Protocol):
    """Knows the materials and knives of a cutting station and how deep the item is cut."""

    def materials(self) -> list[str]: ...

    def knives(self) -> list[str]: ...

    def cut_progress(self) -> CutProgress: ...


@runtime_checkable
class FlightExperimenter(Protocol):
    """Knows whether the vehicle touched anything since the last reset, and the obstacles' ground truth."""

    def collided(self) -> bool: ...

    def ground_truth(self) -> np.ndarray:
        """The obstacle segmentation of the current camera view, bool (H, W)."""
        ...
