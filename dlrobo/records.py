"""An append-only JSON-lines log of finished work items, for long jobs that resume after a kill.

Each finished item is appended as one line and fsynced after its files are in place; on resume, a line
cut short by a kill (or naming files that are gone) is dropped and that item is done again. `settings`
(what decides an item's content: the seed, the preset, ...) go into every line, and resuming with other
settings is a clear error instead of a directory that silently mixes two runs.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dlrobo.errors import BadInputError


class RecordLog:
    def __init__(self, path: str | os.PathLike[str], settings: dict | None = None) -> None:
        self.path = Path(path)
        self.settings = dict(settings or {})
        self._fh: Any = None

    def load(self, keep: Callable[[dict], bool] = lambda rec: True) -> dict[int, dict]:
        """The finished records by their "index", rewriting the log without partial or rejected lines."""
        records: dict[int, dict] = {}
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                    index = int(rec["index"])
                except (ValueError, KeyError, TypeError):
                    continue
                if keep(rec):
                    self._check(rec.pop("settings", {}))
                    records[index] = rec
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("w") as fh:
            fh.writelines(json.dumps(self._line(r)) + "\n" for r in records.values())
        return records

    def _check(self, written: dict) -> None:
        """Refuse records written with other settings (records from before settings were kept carry none)."""
        for key, value in written.items():
            if key in self.settings and self.settings[key] != value:
                raise BadInputError(
                    f"{self.path.parent} was written with {key} {value!r}, not {self.settings[key]!r}: resume it "
                    "with the same settings, or choose an empty directory"
                )

    def _line(self, record: dict) -> dict:
        return {**record, "settings": self.settings} if self.settings else record

    def append(self, record: dict) -> None:
        if self._fh is None:
            self._fh = self.path.open("a")
        self._fh.write(json.dumps(self._line(record)) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> RecordLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
