"""Sweep results on disk: one JSON line per flight, appended as it lands, keyed by its hash.

Why JSON lines and not Parquet: a line is written and flushed the moment a flight ends,
so an interrupted sweep (Ctrl-C, a killed client, a power cut) loses at most the line
being written, which :class:`ResultStore` recognises and drops on reading; appending a
row to a Parquet file means rewriting it or leaving a row group per flight, and needs
pyarrow (tens of MB) on every machine that reads results. A sweep's lines are small
(a few hundred bytes), greppable, and load with ``json`` or ``pandas.read_json(lines=True)``.

Record layout (one object per line)::

    {"key": "3f9c...", "params": {"controller.q_tau_s": 0.08, ..., "scenario": "steady-5",
     "controller": "dob", "seed": 0}, "tracking": false, "metrics": {"rms_xy_m": ...},
     "stability": {"hinf_dq": ..., "hinf_full_loop": ...}, "error": null,
     "timing": {"sim_s": 78.0, "wall_s": 2.9, "cpu_s": 2.4, "pid": 4242}}

Non-finite floats (a flight that never settled) are written as ``null``. ``timing`` is
the only part that depends on where and when the flight ran.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TextIO

from hexdob_gcs.jsonutil import json_clean

RESULTS_NAME = "flights.jsonl"


def dumps(record: Mapping[str, Any]) -> str:
    """One record as a JSON line (no newline), non-finite floats as null."""
    return json.dumps(json_clean(record), sort_keys=True, allow_nan=False, separators=(",", ":"))


class ResultStore:
    """The results file of one sweep (``DIR/flights.jsonl``): read what is there, append.

    Parameters
    ----------
    directory
        Where the file lives (created if needed).
    """

    def __init__(self, directory: str | Path) -> None:
        self.dir = Path(directory)
        self.path = self.dir / RESULTS_NAME
        self.records: dict[str, dict[str, Any]] = {}
        self.dropped_lines = 0
        self._fh: TextIO | None = None
        self._load()

    def _load(self) -> None:
        if not self.path.exists():
            return
        with self.path.open("r", encoding="utf-8") as fh:
            for line in fh:
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    self.dropped_lines += 1  # the line being written when it stopped
                    continue
                if isinstance(rec, dict) and isinstance(rec.get("key"), str):
                    self.records[rec["key"]] = rec

    def __contains__(self, key: object) -> bool:
        return key in self.records

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.records.values())

    def ok_records(self) -> list[dict[str, Any]]:
        """Records of flights that flew (no error)."""
        return [r for r in self.records.values() if not r.get("error")]

    def append(self, record: Mapping[str, Any]) -> None:
        """Write one record and flush it to disk at once."""
        if self._fh is None:
            self.dir.mkdir(parents=True, exist_ok=True)
            # a partial last line (interrupted write) must not glue onto the next record
            needs_nl = self.path.exists() and self.path.stat().st_size > 0 and not self._ends_with_newline()
            self._fh = self.path.open("a", encoding="utf-8")
            if needs_nl:
                self._fh.write("\n")
        line = dumps(record)
        self._fh.write(line + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.records[str(record["key"])] = json.loads(line)

    def _ends_with_newline(self) -> bool:
        with self.path.open("rb") as fh:
            fh.seek(-1, os.SEEK_END)
            return fh.read(1) == b"\n"

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
