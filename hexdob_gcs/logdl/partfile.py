"""A log being downloaded: ``NAME.part`` holds the bytes at their offsets, ``NAME.part.json``
which ranges of it arrived; ``NAME`` appears only once every byte of the entry did.

The ranges file is written after the data it names are flushed and synced, and replaced
atomically, so after a crash it may name less than the ``.part`` holds, never more. A
second run with the same entry (id, size and time as listed) continues from it; another
entry under the same name (a log erased and numbered again, a log still being written
that grew) starts over, and says so. :meth:`PartFile.finish` renames only a ``.part`` of
exactly the entry's size whose ranges cover all of it; anything else stays a ``.part``.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any, BinaryIO

from hexdob_gcs.logdl.core import LogEntry, Ranges

SCHEMA = "hexdob-logpart/1"
#: buffered bytes written in one go
FLUSH_BYTES = 1 << 18


class PartError(Exception):
    """A download that cannot be written or finished (the message says which file and why)."""


def part_paths(final: Path) -> tuple[Path, Path]:
    return final.with_name(final.name + ".part"), final.with_name(final.name + ".part.json")


class PartFile:
    """The ``.part`` of one entry: open (resuming), write, checkpoint, finish."""

    def __init__(self, final: Path, entry: LogEntry) -> None:
        self.final = final
        self.entry = entry
        self.part, self.meta = part_paths(final)
        self.notes: list[str] = []
        self._f: BinaryIO | None = None
        self._buf = bytearray()
        self._buf_ofs = 0
        self._ranges = Ranges()  # what is flushed to the file

    def _identity(self) -> dict[str, int]:
        e = self.entry
        return {"id": e.id, "size": e.size, "time_utc": e.time_utc}

    def _load_meta(self) -> Ranges | None:
        try:
            doc: Any = json.loads(self.meta.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA or doc.get("entry") != self._identity():
            self.notes.append(f"{self.part.name} is of another log (or one that changed since): started over")
            return None
        try:
            ranges = Ranges([(int(a), int(b)) for a, b in doc.get("ranges", [])])
        except (TypeError, ValueError):
            return None
        size = self.part.stat().st_size if self.part.exists() else 0
        # never believe a range the file does not hold
        return Ranges([(a, min(b, size)) for a, b in ranges.as_list() if a < size])

    def open(self) -> Ranges:
        """Open (or create) the ``.part``; the ranges already in it."""
        self.final.parent.mkdir(parents=True, exist_ok=True)
        have = self._load_meta() if self.part.exists() else None
        try:
            if have is None:
                self._f = open(self.part, "w+b")  # noqa: SIM115 - closed by close()
            else:
                self._f = open(self.part, "r+b")  # noqa: SIM115
                if have.total():
                    self.notes.append(f"resuming {self.part.name}: {have.total()} of {self.entry.size} bytes "
                                      "already here")
        except OSError as exc:
            raise PartError(f"cannot write {self.part}: {exc.strerror or exc}") from None
        self._ranges = Ranges(have.as_list() if have else [])
        if have is None:
            self._save_meta()
        return Ranges(self._ranges.as_list())

    def write(self, ofs: int, data: bytes) -> None:
        """Bytes at ``ofs`` (buffered while contiguous)."""
        if not data:
            return
        if self._buf and ofs != self._buf_ofs + len(self._buf):
            self._flush()
        if not self._buf:
            self._buf_ofs = ofs
        self._buf += data
        if len(self._buf) >= FLUSH_BYTES:
            self._flush()

    def _flush(self) -> None:
        if not self._buf or self._f is None:
            return
        try:
            self._f.seek(self._buf_ofs)
            self._f.write(self._buf)
        except OSError as exc:
            raise PartError(f"cannot write {self.part}: {exc.strerror or exc}") from None
        self._ranges.add(self._buf_ofs, self._buf_ofs + len(self._buf))
        self._buf = bytearray()

    def checkpoint(self) -> None:
        """Flush, sync, then record the ranges (atomically)."""
        self._flush()
        if self._f is None:
            return
        try:
            self._f.flush()
            os.fsync(self._f.fileno())
        except OSError as exc:
            raise PartError(f"cannot write {self.part}: {exc.strerror or exc}") from None
        self._save_meta()

    def _save_meta(self) -> None:
        doc = {"schema": SCHEMA, "entry": self._identity(), "ranges": self._ranges.as_list()}
        tmp = self.meta.with_name(self.meta.name + ".tmp")
        try:
            tmp.write_text(json.dumps(doc), encoding="utf-8")
            os.replace(tmp, self.meta)
        except OSError as exc:
            raise PartError(f"cannot write {self.meta}: {exc.strerror or exc}") from None

    def finish(self) -> bool:
        """Rename to the final name if every byte of the entry is here; True if it was."""
        self.checkpoint()
        size = self.entry.size
        if self._ranges.missing_in(0, size) or self._f is None:
            return False
        self._f.truncate(size)
        self._f.close()
        self._f = None
        real = self.part.stat().st_size
        if real != size:
            self.notes.append(f"{self.part.name} holds {real} bytes, the log {size}: not renamed")
            return False
        os.replace(self.part, self.final)
        with contextlib.suppress(OSError):
            self.meta.unlink()
        return True

    def close(self) -> None:
        """Checkpoint and close (what arrived stays in the ``.part``)."""
        if self._f is None:
            return
        try:
            self.checkpoint()
        finally:
            with contextlib.suppress(OSError):
                self._f.close()
            self._f = None
