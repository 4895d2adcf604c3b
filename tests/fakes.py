"""Fake entry points and in-test plugin classes for the discovery and CLI tests."""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import typer

from dlrobo.backend import Backend
from dlrobo.capabilities import Vehicle
from dlrobo.errors import NotBuiltError
from dlrobo.task import Task
from dlrobo.testing import FakeBackend


@dataclass
class FakeDist:
    name: str
    version: str = "1.2.3"

    @property
    def metadata(self) -> dict[str, str]:
        return {"Name": self.name}


@dataclass
class FakeEntryPoint:
    """Quacks like importlib.metadata.EntryPoint; `target` is returned by load() (or raised)."""

    name: str
    group: str
    target: Any
    dist: FakeDist | None = None

    def load(self) -> Any:
        if isinstance(self.target, BaseException):
            raise self.target
        return self.target


class EchoTask(Task):
    summary = "A task for tests."
    needs = MappingProxyType({"robot": ("rgbd_camera",)})

    def cli(self) -> typer.Typer:
        app = typer.Typer(no_args_is_help=True)

        @app.command("hello")
        def hello() -> None:
            """Say hello."""
            typer.echo("hello")

        @app.command("other")
        def other() -> None:
            """Exist so that the group keeps its sub-command names."""

        return app


class VehicleBackend(Backend, Vehicle):
    """Declares a vehicle and has its protocol's members, but flies nowhere."""

    kind = "aerial_vehicle"
    capabilities = frozenset({"mavlink_vehicle"})
    camera_model = MappingProxyType({"width": 32, "height": 24, "fov_x_rad": 1.0, "pitch_rad": 0.0})
    link_errors = image_retries = signature_drops = 0
    signed = False

    def fly_to(self, target):
        raise NotBuiltError("this fake vehicle does not fly")


def task_ep(name: str, target: Any = EchoTask, dist: str = "dist-a") -> FakeEntryPoint:
    return FakeEntryPoint(name, "dlrobo.tasks", target, FakeDist(dist))


def backend_ep(name: str, target: Any = FakeBackend, dist: str = "dist-a") -> FakeEntryPoint:
    return FakeEntryPoint(name, "dlrobo.backends", target, FakeDist(dist))
