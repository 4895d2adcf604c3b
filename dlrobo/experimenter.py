"""The person at the keyboard as the experimenter of a real robot, as the thesis's experimenters were.

A simulated backend's `experimenter()` places objects and judges outcomes by physics; a real robot has
none, so a task that needs a `dlrobo.capabilities.TabletopExperimenter` asks the person instead: to place
each object where the trial says, to clear the table, whether a viable grasp is visible, which gripper
setting to mount, and whether the object is still held after the lift.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from dlrobo.capabilities import TabletopExperimenter
from dlrobo.errors import BadInputError
from dlrobo.types import GraspCommand, GraspOutcome

Ask = Callable[[str], str]


def person_at_keyboard(role: type, ask: Ask | None = None) -> Any | None:
    """A keyboard experimenter for `role`, or None where no person can fill it (or no terminal is attached
    and no `ask` was given)."""
    if ask is None:
        if not sys.stdin.isatty():
            return None
        ask = input
    if role is TabletopExperimenter:
        return KeyboardTabletop(ask)
    return None


def _yes(answer: str, default: bool) -> bool:
    answer = answer.strip().lower()
    if not answer:
        return default
    if answer in ("y", "yes"):
        return True
    if answer in ("n", "no"):
        return False
    raise BadInputError(f"answer y or n, not {answer!r}")


class KeyboardTabletop:
    """A TabletopExperimenter who is a person: every question goes through `ask(prompt) -> answer`."""

    def __init__(self, ask: Ask) -> None:
        self.ask = ask
        self._objects: list[dict[str, Any]] = []
        self._placed: str = "object"

    def catalogue(self) -> list[dict[str, Any]]:
        if not self._objects:
            names = [n.strip() for n in self.ask("Name the objects on the shelf (category:name, comma-separated): ")
                     .split(",") if n.strip()]  # fmt: skip
            if not names:
                raise BadInputError("no objects named: nothing to grasp")
            for k, entry in enumerate(names):
                category, _, name = entry.rpartition(":")
                self._objects.append({"object_id": k, "category": category or "object", "name": name})
        return self._objects

    def place(self, object_id: int, x: float, y: float, yaw: float, seed: int = 0) -> None:
        self._placed = self.catalogue()[int(object_id)]["name"]
        self.ask(f"Place the {self._placed} {x * 100:+.0f} cm ahead and {y * 100:+.0f} cm left of the workspace "
                 f"centre, turned {np.rad2deg(yaw) % 360:.0f} deg; press Enter when done. ")  # fmt: skip

    def clear(self) -> None:
        self.ask("Clear the table (the robot takes the background frame); press Enter when done. ")

    def viable(self, commands: Iterable[GraspCommand], setting: str) -> bool:
        return _yes(self.ask(f"Is a viable grasp of the {self._placed} visible and reachable "
                             f"({setting} gripper)? [Y/n] "), True)  # fmt: skip

    def setting_for(self, object_id: int, tries: Mapping[str, Iterable[GraspCommand]]) -> str:
        options = list(tries)
        if len(options) == 1:
            return options[0]
        name = self.catalogue()[int(object_id)]["name"]
        answer = self.ask(f"Which gripper setting for the {name}? ({'/'.join(options)}) [{options[0]}] ").strip()
        if answer and answer not in options:
            raise BadInputError(f"choose a setting of {', '.join(options)}, not {answer!r}")
        return answer or options[0]

    def judge(self, outcome: GraspOutcome) -> str:
        if outcome.cause in ("unreachable", "collision"):  # the robot knows these itself
            return outcome.cause
        held = _yes(self.ask(f"Is the {self._placed} still held after the lift? [y/n] "), False)
        return "held" if held else "dropped"
