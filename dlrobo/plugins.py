"""Plugin discovery through the entry-point groups `dlrobo.tasks` and `dlrobo.backends`, and the tasks' own
plug-in points (`Task.extensions`, e.g. grasp detectors), which load one at a time when a command names one.

The core names no plugin: first-party plugins are found exactly as third-party ones are. Each entry
point loads in its own try, so one broken plugin costs one warning on stderr and nothing else.

Environment switches:
    DLROBO_STRICT_PLUGINS=1   a plugin that fails to load is an error instead of a warning
    DLROBO_LOAD_PLUGINS=a,b   load only the plugins with these names (empty: load none)
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from dlrobo.backend import Backend
from dlrobo.errors import BadInputError, PluginError
from dlrobo.task import Task

TASK_GROUP = "dlrobo.tasks"
BACKEND_GROUP = "dlrobo.backends"
GROUPS: Mapping[str, type] = {TASK_GROUP: Task, BACKEND_GROUP: Backend}


@dataclass(frozen=True)
class PluginInfo:
    """One loaded entry point: its registry key, the class it names, and where it came from."""

    name: str
    group: str
    obj: Any
    distribution: str
    version: str


@dataclass
class Registry:
    """The loaded plugins, keyed by entry-point name, plus what failed to load."""

    tasks: dict[str, PluginInfo] = field(default_factory=dict)
    backends: dict[str, PluginInfo] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    def by_group(self, group: str) -> dict[str, PluginInfo]:
        return self.tasks if group == TASK_GROUP else self.backends

    def create(self, info: PluginInfo, **options: Any) -> Any:
        """A new instance of a registered class, named by its registry key."""
        instance = info.obj(**options)
        instance.name = info.name
        return instance


def _distribution(ep: Any) -> tuple[str, str]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "unknown", "unknown"
    return dist.metadata["Name"] or dist.name, dist.version


def strict_plugins(env: Mapping[str, str] | None = None) -> bool:
    """DLROBO_STRICT_PLUGINS set to anything but empty, 0, false or no."""
    env = os.environ if env is None else env
    return env.get("DLROBO_STRICT_PLUGINS", "").strip().lower() not in ("", "0", "false", "no")


def _load_filter(env: Mapping[str, str]) -> set[str] | None:
    raw = env.get("DLROBO_LOAD_PLUGINS")
    if raw is None:
        return None
    return {part.strip() for part in raw.split(",") if part.strip()}


def _check(obj: Any, base: type, name: str) -> None:
    if not (isinstance(obj, type) and issubclass(obj, base)):
        raise TypeError(f"entry point {name!r} must name a subclass of {base.__module__}.{base.__name__}")


def installed_entry_points() -> list[Any]:
    return [ep for group in GROUPS for ep in metadata.entry_points(group=group)]


def discover(
    entry_points: Iterable[Any] | None = None,
    env: Mapping[str, str] | None = None,
    warn: Callable[[str], None] | None = None,
) -> Registry:
    """Load every dlrobo entry point (or those given) into a fresh Registry."""
    env = os.environ if env is None else env
    warn = warn or (lambda msg: print(f"warning: {msg}", file=sys.stderr))
    strict = strict_plugins(env)
    only = _load_filter(env)
    registry = Registry()
    eps = installed_entry_points() if entry_points is None else list(entry_points)
    seen: set[tuple[str, str, str]] = set()
    for ep in eps:
        if ep.group not in GROUPS or (only is not None and ep.name not in only):
            continue
        dist_name, version = _distribution(ep)
        key = (ep.group, ep.name, dist_name)
        if key in seen:  # the same distribution found twice on sys.path: not a clash
            continue
        seen.add(key)
        table = registry.by_group(ep.group)
        if ep.name in table:
            other = table[ep.name].distribution
            raise PluginError(
                f"two plugins are named {ep.name!r} in {ep.group}: one from distribution {other!r}, "
                f"one from {dist_name!r}. Uninstall one of them (pip uninstall {dist_name})."
            )
        try:
            obj = ep.load()
            _check(obj, GROUPS[ep.group], ep.name)
        except Exception as exc:  # a broken plugin must not break the others
            msg = (
                f"plugin {ep.name!r} ({ep.group}) from distribution {dist_name!r} failed to load: "
                f"{type(exc).__name__}: {exc}"
            )
            if strict:
                raise PluginError(msg) from exc
            registry.failures.append(msg)
            warn(msg + " (it is skipped; DLROBO_STRICT_PLUGINS=1 makes this an error)")
            continue
        table[ep.name] = PluginInfo(ep.name, ep.group, obj, dist_name, version)
    registry.tasks = dict(sorted(registry.tasks.items()))
    registry.backends = dict(sorted(registry.backends.items()))
    return registry


def extension_points(group: str, entry_points: Iterable[Any] | None = None) -> dict[str, PluginInfo]:
    """The entry points of a task's plug-in group, by name, not loaded (`obj` is the entry point itself)."""
    eps = metadata.entry_points(group=group) if entry_points is None else [e for e in entry_points if e.group == group]
    found: dict[str, PluginInfo] = {}
    for ep in eps:
        dist_name, version = _distribution(ep)
        if ep.name in found and found[ep.name].distribution != dist_name:
            raise PluginError(
                f"two plugins are named {ep.name!r} in {group}: one from distribution "
                f"{found[ep.name].distribution!r}, one from {dist_name!r}. Uninstall one of them."
            )
        found[ep.name] = PluginInfo(ep.name, group, ep, dist_name, version)
    return dict(sorted(found.items()))


def task_extensions(registry: Registry) -> Iterable[tuple[str, str, PluginInfo]]:
    """(key, task name, entry point) of every loaded task's plug-in points, not loaded."""
    for task in registry.tasks.values():
        for key, group in task.obj.extensions.items():
            for info in extension_points(group).values():
                yield key, task.name, info


def load_extension(group: str, name: str, what: str = "plugin", entry_points: Iterable[Any] | None = None) -> Any:
    """The object entry point `name` of `group` names; an unknown name or one that fails to load is a
    one-line error naming the installed ones."""
    found = extension_points(group, entry_points)
    if name not in found:
        known = ", ".join(found) or "none"
        raise BadInputError(f"no {what} named {name!r} is installed (entry-point group {group}; installed: {known})")
    info = found[name]
    try:
        return info.obj.load()
    except Exception as exc:
        raise PluginError(
            f"{what} {name!r} from distribution {info.distribution!r} failed to load: {type(exc).__name__}: {exc}"
        ) from exc
