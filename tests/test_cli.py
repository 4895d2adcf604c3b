import json

import pytest
import typer
from typer.testing import CliRunner

from dlrobo import __version__
from dlrobo.cli import make_app
from dlrobo.plugins import discover
from tests.fakes import EchoTask, VehicleBackend, backend_ep, task_ep

runner = CliRunner()


def invoke(args, registry=None):
    return runner.invoke(make_app(registry), args)


@pytest.fixture(scope="module")
def real_app():
    return make_app(discover(env={}))


def test_version():
    result = invoke(["--version"])
    assert result.exit_code == 0 and result.stdout.strip() == f"dlrobo {__version__}"


def test_plugins_json_is_exactly_one_object_listing_the_first_party_plugins(real_app):
    result = runner.invoke(real_app, ["plugins", "--json"])
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    assert set(doc) == {"tasks", "backends", "detectors"}  # detectors: the grasp task's plug-in point
    tasks = {t["name"]: t for t in doc["tasks"]}
    backends = {b["name"]: b for b in doc["backends"]}
    assert {"grasp", "cut", "avoid"} <= set(tasks) and {"pr2", "baxter", "airrobot", "neurochip"} <= set(backends)
    assert set(tasks["avoid"]) == {"name", "version", "distribution", "needs"}
    assert set(backends["pr2"]) == {"name", "version", "distribution", "kind", "capabilities"}
    assert tasks["avoid"]["needs"] == ["mavlink_vehicle", "spiking_compute"]
    assert "force_control" in backends["pr2"]["capabilities"]
    assert backends["neurochip"]["kind"] == "compute"


def test_plugins_table_lists_every_plugin(real_app):
    result = runner.invoke(real_app, ["plugins"])
    assert result.exit_code == 0
    for name in ("grasp", "cut", "avoid", "pr2", "baxter", "airrobot", "neurochip"):
        assert name in result.stdout


def test_broken_plugin_does_not_break_help_or_other_commands():
    warnings: list[str] = []
    registry = discover(
        [task_ep("wobbly", ImportError("No module named 'wobbly'"), dist="wobbly-dist"), task_ep("echo")],
        env={},
        warn=warnings.append,
    )
    assert len(warnings) == 1 and "wobbly-dist" in warnings[0]
    assert invoke(["--help"], registry).exit_code == 0
    result = invoke(["echo", "hello"], registry)
    assert result.exit_code == 0 and result.stdout.strip() == "hello"


def test_task_whose_cli_fails_is_skipped_with_a_warning(capsys):
    class BadCli(EchoTask):
        def cli(self):
            raise RuntimeError("cannot build")

    registry = discover([task_ep("bad", BadCli, dist="bad-dist"), task_ep("echo")], env={})
    app = make_app(registry)
    err = capsys.readouterr().err
    assert "bad-dist" in err and "cannot build" in err and registry.failures
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0 and "echo" in result.stdout and "bad" not in result.stdout.split()


def test_incompatible_composition_exits_2_and_lists_what_fits(real_app):
    result = runner.invoke(real_app, ["avoid", "fly", "--robot", "pr2"])
    assert result.exit_code == 2
    assert "airrobot" in result.stderr and "mavlink_vehicle" in result.stderr
    assert "Traceback" not in result.output and len(result.stderr.strip().splitlines()) == 1


def test_incompatible_compute_is_checked_too(real_app):
    result = runner.invoke(real_app, ["avoid", "fly", "--robot", "airrobot", "--compute", "pr2"])
    assert result.exit_code == 2 and "neurochip" in result.stderr and "--compute" in result.stderr


def test_unknown_backend_exits_2_and_lists_the_installed_ones(real_app):
    result = runner.invoke(real_app, ["grasp", "run", "--robot", "r2d2"])
    assert result.exit_code == 2
    assert "r2d2" in result.stderr and "pr2" in result.stderr and "baxter" in result.stderr


def test_fitting_backends_come_from_capabilities_not_names():
    registry = discover(
        [task_ep("avoid", discover(env={}).tasks["avoid"].obj), backend_ep("hover", VehicleBackend)], env={}
    )
    result = invoke(["avoid", "fly", "--robot", "hover", "--compute", "hover"], registry)
    assert result.exit_code == 2 and "spiking_compute" in result.stderr and "No installed backend fits" in result.stderr


def test_unbuilt_commands_say_so_in_one_line_and_exit_3():
    from dlrobo.errors import not_built

    class Unfinished(EchoTask):
        def cli(self):
            def later() -> None:
                raise not_built("later", 99)

            return later

    result = invoke(["later"], discover([task_ep("later", Unfinished)], env={}))
    assert result.exit_code == 3
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "not built yet" in lines[0] and "#99" in lines[0]


def test_unexpected_exception_is_one_line_without_debug_and_a_traceback_with_it():
    class Crashing(EchoTask):
        def cli(self):
            def crash() -> None:
                raise ZeroDivisionError("divided by zero")

            return crash

    registry = discover([task_ep("crash", Crashing)], env={})
    result = invoke(["crash"], registry)
    assert result.exit_code == 1
    assert "ZeroDivisionError: divided by zero" in result.stderr and "--debug" in result.stderr
    assert "Traceback" not in result.output
    debug = invoke(["--debug", "crash"], registry)
    assert isinstance(debug.exception, ZeroDivisionError)


def test_usage_errors_keep_exit_code_2(real_app):
    result = runner.invoke(real_app, ["grasp", "detect", "--octopus"])
    assert result.exit_code == 2


def test_duplicate_plugin_name_stops_the_console_script(monkeypatch, capsys):
    import dlrobo.cli as cli

    def clash(*_a, **_k):
        return discover([backend_ep("pr2", dist="dlrobo"), backend_ep("pr2", dist="other-pr2")], env={})

    monkeypatch.setattr(cli, "discover", clash)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err
    assert "'dlrobo'" in err and "'other-pr2'" in err


def test_error_messages_keep_their_brackets():
    from dlrobo.errors import BadInputError

    class Failing(EchoTask):
        def cli(self):
            app = typer.Typer(no_args_is_help=True)

            @app.command("hello")
            def hello() -> None:
                raise BadInputError("unknown table [materal.x] (use [material.X], [knife.X])")

            @app.command("crash")
            def crash() -> None:
                raise ValueError("index [3] out of range")

            return app

    registry = discover([task_ep("failing", Failing)], env={})
    result = invoke(["failing", "hello"], registry)
    assert result.exit_code == 2 and "(use [material.X], [knife.X])" in result.stderr
    assert "[materal.x]" in result.stderr
    result = invoke(["failing", "crash"], registry)
    assert result.exit_code == 1 and "index [3] out of range" in result.stderr


def test_progress_is_a_line_per_tenth_off_a_terminal_and_a_bar_on_one(monkeypatch):
    import io

    from rich.console import Console

    from dlrobo import progress as prog

    log = io.StringIO()
    clock = iter(range(0, 10_000, 10))  # each update 10 s after the last
    monkeypatch.setattr(prog.time, "monotonic", lambda: float(next(clock)))
    with prog.progress(Console(file=log, width=200)) as update:
        for done in range(0, 41):
            update("render", done / 40)
    lines = log.getvalue().splitlines()
    assert len(lines) == 10 and lines[0] == "render: 10% after 0:40, about 6:00 left"
    assert lines[-1] == "render: 100% after 6:40"
    log = io.StringIO()
    monkeypatch.setattr(prog, "LINE_EVERY_S", 25.0)  # a slow stage is still heard from between tenths
    with prog.progress(Console(file=log, width=200)) as update:
        for done in range(500, 506):  # resumed half done
            update("train", done / 1000)
    assert log.getvalue().splitlines() == [
        "train: 50% done before this run",
        "train: 50% after 0:30, about 1:22:50 left",
    ]
    tty = io.StringIO()
    with prog.progress(Console(file=tty, force_terminal=True, width=100)) as update:
        update("render", 0.5)
    assert "render" in tty.getvalue() and "50%" in tty.getvalue()
