"""The `dlrobo` command: an app factory that mounts every discovered task plugin.

`make_app()` builds a fresh app each call (nothing is attached at import time), and `DlroboGroup.invoke`
is the one place where domain errors become a one-line message and an exit code.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from typer.core import TyperGroup

from dlrobo import __version__
from dlrobo.errors import DlroboError, PluginError
from dlrobo.plugins import Registry, discover, strict_plugins, task_extensions

stderr = Console(stderr=True, highlight=False, soft_wrap=True)


@dataclass
class AppState:
    """What every command can reach through `ctx.find_root().obj`."""

    registry: Registry
    debug: bool = False


def _debug_requested(ctx: typer.Context) -> bool:
    return bool(ctx.params.get("debug")) or os.environ.get("DLROBO_DEBUG", "") not in ("", "0")


class DlroboGroup(TyperGroup):
    """The root group: turns errors into one line on stderr and an exit code (2 usage, 1 run time)."""

    def invoke(self, ctx: typer.Context) -> Any:
        try:
            return super().invoke(ctx)
        except (typer.Exit, typer.Abort):
            raise
        except DlroboError as exc:
            if _debug_requested(ctx):
                traceback.print_exc()
            stderr.print(f"[bold red]error:[/] {escape(str(exc))}", markup=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            stderr.print("interrupted")
            raise typer.Exit(130) from None
        except Exception as exc:
            if _debug_requested(ctx):
                raise
            if getattr(exc, "exit_code", None) is not None and type(exc).__module__.startswith("typer"):
                raise  # typer's own usage errors keep their formatting and exit code
            stderr.print(
                f"[bold red]error:[/] {type(exc).__name__}: {escape(str(exc))}"
                " (run again with --debug for the traceback)",
                markup=True,
            )
            raise typer.Exit(1) from None


def _plugins_table(registry: Registry) -> Table:
    table = Table(title="dlrobo plugins", show_lines=False)
    for col in ("type", "name", "version", "distribution", "kind", "needs / capabilities"):
        table.add_column(col)
    for info in registry.tasks.values():
        table.add_row("task", info.name, info.version, info.distribution, "", ", ".join(info.obj.all_needs()))
    for info in registry.backends.values():
        table.add_row(
            "backend",
            info.name,
            info.version,
            info.distribution,
            info.obj.kind,
            ", ".join(sorted(info.obj.capabilities)),
        )
    for key, task, i in task_extensions(registry):
        table.add_row(key.rstrip("s"), i.name, i.version, i.distribution, f"{task} plug-in", "")
    return table


def plugins_document(registry: Registry) -> dict[str, list[dict[str, Any]]]:
    """The `dlrobo plugins --json` object: tasks, backends, and each task's plug-in points by their key."""
    doc: dict[str, list[dict[str, Any]]] = {
        "tasks": [
            {"name": i.name, "version": i.version, "distribution": i.distribution, "needs": i.obj.all_needs()}
            for i in registry.tasks.values()
        ],
        "backends": [
            {
                "name": i.name,
                "version": i.version,
                "distribution": i.distribution,
                "kind": i.obj.kind,
                "capabilities": sorted(i.obj.capabilities),
            }
            for i in registry.backends.values()
        ],
    }
    for key, task, i in task_extensions(registry):
        doc.setdefault(key, []).append({"name": i.name, "version": i.version, "distribution": i.distribution,
                                        "task": task})  # fmt: skip
    return doc


def _mount_tasks(app: typer.Typer, registry: Registry) -> None:
    for info in registry.tasks.values():
        try:
            task = registry.create(info)
            commands = task.cli()
        except Exception as exc:  # a task whose cli() fails is a broken plugin like any other
            msg = f"plugin {info.name!r} from distribution {info.distribution!r} failed to build its commands"
            msg += f": {type(exc).__name__}: {exc}"
            if strict_plugins():
                raise PluginError(msg) from exc
            registry.failures.append(msg)
            print(f"warning: {msg}", file=sys.stderr)
            continue
        if isinstance(commands, typer.Typer):
            app.add_typer(commands, name=info.name, help=task.summary)
        else:
            app.command(name=info.name, help=task.summary)(commands)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"dlrobo {__version__}")
        raise typer.Exit()


def make_app(registry: Registry | None = None) -> typer.Typer:
    """Build the whole CLI: core commands plus every task plugin in `registry` (discovered if None)."""
    registry = discover() if registry is None else registry
    app = typer.Typer(
        cls=DlroboGroup,
        name="dlrobo",
        help="Deep learning for robot perception and control (Lenz 2016): grasp, cut, avoid.",
        no_args_is_help=True,
        pretty_exceptions_enable=False,
        add_completion=False,
        context_settings={"help_option_names": ["-h", "--help"]},
    )

    @app.callback()
    def root(
        ctx: typer.Context,
        version: Annotated[
            bool,
            typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit."),
        ] = False,
        debug: Annotated[bool, typer.Option("--debug", help="Show full tracebacks on errors.")] = False,
    ) -> None:
        ctx.obj = AppState(registry=registry, debug=debug)

    @app.command("plugins")
    def plugins(
        as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of a table.")] = False,
    ) -> None:
        """List the installed task plugins and backends."""
        if as_json:
            typer.echo(json.dumps(plugins_document(registry), indent=2))
        else:
            Console().print(_plugins_table(registry))

    _mount_tasks(app, registry)
    return app


def command_line() -> str:
    """The command that is running, for the cards of results and models (`dlrobo ...`)."""
    if sys.argv and Path(sys.argv[0]).name in ("dlrobo", "__main__.py"):
        return " ".join(["dlrobo", *sys.argv[1:]])
    return "dlrobo (called from Python)"


def _terminated(signum: int, _frame: Any) -> None:
    """SIGTERM (`kill`, a batch system's time limit) unwinds like Ctrl-C: worker pools are terminated, child
    processes stopped and temporary files removed on the way out, instead of leaving orphans computing."""
    stderr.print("terminated")
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    signal.signal(signal.SIGTERM, _terminated)
    # OpenCV prints its decoders' complaints (e.g. "IHDR chunk shall be first") on stderr; the CLI's own
    # error line already says which file is unreadable. A user's setting wins.
    os.environ.setdefault("OPENCV_LOG_LEVEL", "FATAL")
    try:
        app = make_app()
    except DlroboError as exc:  # e.g. two plugins with one name: nothing can be built
        stderr.print(f"[bold red]error:[/] {escape(str(exc))}", markup=True)
        raise SystemExit(exc.exit_code) from None
    app(args=argv, prog_name="dlrobo")
