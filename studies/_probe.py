"""The common ending of the probe scripts in studies/: run the study, print its Markdown, write its JSON."""

import sys
from collections.abc import Callable
from pathlib import Path

from dlrobo.errors import DlroboError
from dlrobo.files import atomic_write_json


def log(message: str) -> None:
    """A probe's progress line, on stderr (its table goes to stdout)."""
    print(message, file=sys.stderr)


def finish(study: Callable[[], dict], markdown: Callable[[dict], str], json_path: Path | None) -> int:
    """0 once the study's table is printed (and its JSON written atomically); 2 with a one-line error."""
    try:
        result = study()
    except DlroboError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(markdown(result))
    if json_path:
        atomic_write_json(json_path, result)
    return 0
