"""Progress of long commands: a rich bar on a terminal, plain log lines in a batch job or a log file.

`progress(console)` yields `update(stage, fraction)`. On a terminal each stage gets a bar with its elapsed
and remaining time. Where the console is not a terminal (nohup, a cluster's log), rich draws nothing until
the end, so each stage is written as a line at every tenth done (and at most every LINE_EVERY_S seconds
otherwise), with the time since its first update and an estimate of what remains at the rate since then
(a resumed job's first update says how much was done before).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console

LINE_EVERY_S = 300.0

Update = Callable[[str, float], None]


@contextmanager
def progress(console: Console) -> Iterator[Update]:
    if console.is_terminal:
        from rich.progress import (  # noqa: PLC0415
            BarColumn,
            Progress,
            TaskProgressColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        columns = (TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(), TimeElapsedColumn(),
                   TimeRemainingColumn())  # fmt: skip
        with Progress(*columns, console=console) as bar:
            tasks: dict[str, int] = {}

            def update(stage: str, fraction: float) -> None:
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=1.0)
                bar.update(tasks[stage], completed=fraction)

            yield update
        return
    yield _lines(console)


def _lines(console: Console) -> Update:
    first: dict[str, tuple[float, float]] = {}  # stage -> (when, fraction) of its first update
    said: dict[str, tuple[int, float]] = {}  # stage -> (tenths said, when)

    def update(stage: str, fraction: float) -> None:
        now, fraction = time.monotonic(), min(max(fraction, 0.0), 1.0)
        if stage not in first:  # a resumed job starts part done: its rate counts from here
            first[stage], said[stage] = (now, fraction), (int(fraction * 10), now)
            if fraction > 0:
                console.print(f"{stage}: {100 * fraction:.0f}% done before this run", highlight=False)
            return
        (start, done_before), (last_tenths, last_time) = first[stage], said[stage]
        tenths = int(fraction * 10)
        if tenths <= last_tenths and now - last_time < LINE_EVERY_S:
            return
        said[stage] = (max(tenths, last_tenths), now)
        elapsed = now - start
        rate = (fraction - done_before) / elapsed if elapsed > 0 else 0.0
        left = f", about {_clock((1 - fraction) / rate)} left" if fraction < 1 and rate > 0 else ""
        console.print(f"{stage}: {100 * fraction:.0f}% after {_clock(elapsed)}{left}", highlight=False)

    return update


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return (
        f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"
        if seconds >= 3600
        else f"{seconds // 60}:{seconds % 60:02d}"
    )
