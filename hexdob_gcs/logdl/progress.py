"""Sizes in words for the download's lines; the bar itself is :mod:`hexdob_gcs.progress`
(the one every long command uses)."""

from __future__ import annotations


def human_bytes(n: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.2f} {unit}"
    return f"{n:.0f} B"
