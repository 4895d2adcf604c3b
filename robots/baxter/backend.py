"""The simulated Baxter: a Kinect over the table and a parallel gripper with two settings (sec. 2.8): wide
opens to 8 cm and closes to 4 cm, thin opens to 4 cm and closes fully. `reset(..., gripper="thin")` swaps
the fingers. The arm is compliant (errors up to 2 cm); the thesis's visual servoing with the hand camera
centres the gripper on the object, so the arm lands within 0.5 cm, as the PR2's does."""

from __future__ import annotations

from types import MappingProxyType

from dlrobo_sapien.backend import TABLE_HEIGHT_M, SapienTabletopBackend


class BaxterBackend(SapienTabletopBackend):
    summary = "Simulated Rethink Baxter in SAPIEN (mounted Kinect, parallel gripper)"
    capabilities = frozenset({"rgbd_camera", "parallel_gripper"})
    limits = MappingProxyType({"gripper_max_opening_m": 0.08})
    camera_eye = (0.1, 0.0, 1.55)
    camera_target = (0.7, 0.0, TABLE_HEIGHT_M)
    gripper_settings = {"wide": (0.08, 0.04), "thin": (0.04, 0.0)}  # (largest opening, closed width), m
