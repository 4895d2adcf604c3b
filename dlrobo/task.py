"""The Task contract: a task plugin brings models, learning, experiments and sub-commands.

A task declares the capabilities its robot-facing commands need (`needs`, per role) and returns its
commands from `cli()`: either a `typer.Typer` (the task becomes `dlrobo NAME SUB ...`) or a single
command function (the task becomes `dlrobo NAME ...`). The task's module must import nothing heavy at
import time: torch, SAPIEN and friends are imported inside the command bodies.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any, ClassVar

import typer


def finite(value: str | float) -> float:
    """Parser of a task's float options, `typer.Option(parser=finite)`: refuses nan and inf (float() takes both)."""
    number = float(value)
    if not math.isfinite(number):
        raise typer.BadParameter(f"{value!r} is not a finite number")
    return number


class Task:
    """Base class of every task plugin."""

    #: The registry key (entry-point name, the CLI word `dlrobo NAME`), set on each instance.
    name: str = ""
    summary: ClassVar[str] = ""
    #: Capabilities needed per role, e.g. {"robot": ("mavlink_vehicle",), "compute": ("spiking_compute",)}.
    needs: ClassVar[Mapping[str, tuple[str, ...]]] = MappingProxyType({})
    #: The task's own plug-in points, listed by `dlrobo plugins` under each key: key -> entry-point group,
    #: e.g. {"detectors": "dlrobo.grasp_detectors"}. The task loads them (`dlrobo.plugins.load_extension`).
    extensions: ClassVar[Mapping[str, str]] = MappingProxyType({})

    def cli(self) -> typer.Typer | Callable[..., Any]:
        raise NotImplementedError(f"task {self.name or type(self).__name__} must return its commands from cli()")

    @classmethod
    def all_needs(cls) -> list[str]:
        """Every capability any of the task's commands needs, over all roles."""
        return sorted({cap for caps in cls.needs.values() for cap in caps})
