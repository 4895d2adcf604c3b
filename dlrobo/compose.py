"""Task × backend composition: resolve `--robot NAME` / `--compute NAME` and check needs first.

A command calls `open_backend` before it does any work, so that a mismatch is a clear error (exit 2)
that lists the backends which would fit, and nothing has started yet.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from dlrobo.backend import Backend
from dlrobo.capabilities import CAPABILITY_PROTOCOLS
from dlrobo.errors import IncompatibleBackendError, UnknownBackendError
from dlrobo.plugins import Registry, discover


def registry_of(ctx: Any | None) -> Registry:
    """The registry of the running `dlrobo` command (from its typer.Context), else a fresh discovery."""
    state = ctx.find_root().obj if ctx is not None else None
    registry = getattr(state, "registry", None)
    return registry if isinstance(registry, Registry) else discover()


def fitting_backends(registry: Registry, needs: Iterable[str]) -> list[str]:
    need = set(needs)
    return sorted(name for name, info in registry.backends.items() if need <= info.obj.capabilities)


def resolve_backend(
    name: str,
    needs: Iterable[str],
    *,
    command: str,
    option: str = "--robot",
    registry: Registry | None = None,
) -> type[Backend]:
    """The backend class named `name`, checked against `needs`; raises before anything starts."""
    registry = registry or discover()
    needs = sorted(set(needs))
    fits = fitting_backends(registry, needs)
    hint = (
        f"Backends that fit: {', '.join(fits)} (try {option} {fits[0]})."
        if fits
        else ("No installed backend fits; install a plugin that offers them.")
    )
    info = registry.backends.get(name)
    if info is None:
        known = ", ".join(sorted(registry.backends)) or "none"
        raise UnknownBackendError(f"no backend named {name!r} for {option} (installed: {known}). {hint}")
    missing = sorted(set(needs) - info.obj.capabilities)
    if missing:
        raise IncompatibleBackendError(
            f"`{command}` needs {option} with {', '.join(needs)}; {name} ({info.obj.kind}) lacks "
            f"{', '.join(missing)}. {hint}"
        )
    for capability in needs:
        lacking = [m for m in protocol_members(CAPABILITY_PROTOCOLS.get(capability)) if not hasattr(info.obj, m)]
        if lacking:
            raise IncompatibleBackendError(
                f"backend {name} declares {capability} but lacks {', '.join(lacking)} "
                f"(dlrobo.capabilities.{CAPABILITY_PROTOCOLS[capability].__name__})"
            )
    return info.obj


def protocol_members(protocol: type | None) -> list[str]:
    """The methods and attributes a capability protocol asks for (none for an unknown capability)."""
    if protocol is None:
        return []
    names = set(getattr(protocol, "__annotations__", {}))
    names |= {k for k, v in vars(protocol).items() if callable(v) and not k.startswith("_")}
    return sorted(names)


def experimenter_for(backend: Backend, role: type, ask: Callable[[str], str] | None = None) -> Any:
    """Whoever fills the experimenter `role` (a dlrobo.capabilities protocol) for a connected backend: the
    simulator's experimenter where the backend offers one, else the person at the keyboard (`ask` reads
    their answers; by default the terminal). A role no person can fill, or no terminal, is a clear error."""
    from dlrobo.experimenter import person_at_keyboard  # noqa: PLC0415

    offered = backend.experimenter()
    if offered is not None and isinstance(offered, role):
        return offered
    person = person_at_keyboard(role, ask)
    if person is None:
        label = backend.name or type(backend).__name__
        raise IncompatibleBackendError(
            f"backend {label} has no simulator-side experimenter for {role.__name__}, and a person at the "
            "keyboard cannot fill that role; use a simulated backend"
        )
    return person


def open_backend(
    name: str,
    needs: Iterable[str],
    *,
    command: str,
    option: str = "--robot",
    registry: Registry | None = None,
    **options: Any,
) -> Backend:
    """A checked, not yet connected backend instance (use it in a `with` block)."""
    registry = registry or discover()
    resolve_backend(name, needs, command=command, option=option, registry=registry)
    return registry.create(registry.backends[name], **options)
