"""The Backend base: something a task runs on (a simulated robot, a vehicle, a compute target).

A backend declares its kind, capabilities and limits as class attributes, readable before anything is
connected; `connect()` / `close()` (or a `with` block) bracket its use; `act(command)` returns the command
actually sent after safety clipping. What it can do beyond that is one small protocol per capability
(dlrobo.capabilities), which a backend subclasses next to this base; the hooks below are what those
protocols' methods call. Heavy imports (SAPIEN, pymavlink) belong in `_connect`, never at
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
    #: What the robot is modelled as, for reports (e.g. "articulated"); empty where it does not say.
    model: ClassVar[str] = ""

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

    def reset(self, **scene: Any) -> None:
        """Set the robot's world up anew from a task-specific scene description (e.g. the item to cut)."""
        self._require("reset")
        self._reset(**scene)

    def experimenter(self) -> Any | None:
        """The simulator's experimenter (dlrobo.capabilities' roles: placing objects, judging outcomes,
        ground truth), or None for a real robot, whose experimenter is the person at the keyboard."""
        return None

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

    def _select_gripper(self, setting: str) -> None:
        raise NotBuiltError(f"backend {self.name or type(self).__name__}: gripper settings are not built yet")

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
