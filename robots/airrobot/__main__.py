"""`python -m dlrobo_airrobot`: the simulated AirRobot on its own, for a ground station such as MAVProxy
(`sim`), and a MAVLink 2 signing key for it and for `dlrobo avoid fly --signing-key` (`keygen`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from dlrobo.errors import DlroboError

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__.splitlines()[0])


@app.command()
def sim(
    address: Annotated[str, typer.Option(help="Where the vehicle listens (pymavlink).")] = "udpin:127.0.0.1:14550",
    signing_key: Annotated[
        Path | None,
        typer.Option(envvar="DLROBO_MAVLINK_KEY", help="Sign the link; drop unsigned and replayed messages."),
    ] = None,
) -> None:
    """Run the simulated vehicle until Ctrl-C."""
    from dlrobo_airrobot import link  # noqa: PLC0415
    from dlrobo_airrobot.vehicle import Vehicle  # noqa: PLC0415

    key = None if signing_key is None else link.read_key(signing_key)
    vehicle = Vehicle(address, key)
    typer.echo(f"AirRobot simulator on {address} ({'signed' if key else 'unsigned'}); Ctrl-C stops it")
    try:
        vehicle.serve()
    except KeyboardInterrupt:
        typer.echo("stopped")
        raise typer.Exit(130) from None


@app.command()
def keygen(
    path: Annotated[Path, typer.Argument(help="Key file to write (mode 0600).")],
    passphrase: Annotated[
        str | None, typer.Option(help="Derive the key as MAVProxy's `signing setup PASSPHRASE` does (SHA-256).")
    ] = None,
    force: Annotated[bool, typer.Option(help="Replace an existing key file.")] = False,
) -> None:
    """Write a 32-byte MAVLink 2 signing key (random unless a passphrase is given)."""
    from dlrobo_airrobot import link  # noqa: PLC0415

    if path.exists() and not force:
        raise DlroboError(f"{path} exists; --force replaces it")
    typer.echo(f"wrote {link.write_key(path, passphrase)}")


def main() -> None:
    try:
        code = app(standalone_mode=False)  # an int where a command exited with typer.Exit
    except DlroboError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise SystemExit(exc.exit_code) from None
    except Exception as exc:  # click's usage errors
        if hasattr(exc, "show"):
            exc.show()
            raise SystemExit(getattr(exc, "exit_code", 2)) from None
        raise
    raise SystemExit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
