"""Braille-dot plotting into Rich text: time series and a horizontal track.

Each terminal cell holds a 2×4 grid of braille dots (U+2800 block), so a plot of
``w × h`` cells has ``2w × 4h`` dots; braille dots are about square on a usual
terminal font, which keeps the track plot's metres square. A cell can carry one colour:
the series drawn last wins, so draw the reference (truth) first and the estimate over it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from rich.text import Text

# bit of dot (col, row) inside a cell, per the Unicode braille layout
_DOT_BITS = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))
_BRAILLE_BASE = 0x2800


@dataclass(frozen=True, slots=True)
class Series:
    """One line to draw: x and y values (same length; NaN breaks the line) and a style."""

    xs: Sequence[float]
    ys: Sequence[float]
    style: str


class BrailleCanvas:
    """A ``width × height`` cell canvas with data ranges mapped onto its dots."""

    def __init__(
        self,
        width: int,
        height: int,
        x_range: tuple[float, float],
        y_range: tuple[float, float],
    ) -> None:
        self.width = max(1, width)
        self.height = max(1, height)
        self.x0, self.x1 = x_range
        self.y0, self.y1 = y_range
        if not self.x1 > self.x0:
            self.x1 = self.x0 + 1.0
        if not self.y1 > self.y0:
            self.y1 = self.y0 + 1.0
        self._bits = [[0] * self.width for _ in range(self.height)]
        self._style: list[list[str | None]] = [[None] * self.width for _ in range(self.height)]
        self._chars: dict[tuple[int, int], tuple[str, str]] = {}

    @property
    def dots_x(self) -> int:
        return 2 * self.width

    @property
    def dots_y(self) -> int:
        return 4 * self.height

    def to_dot(self, x: float, y: float) -> tuple[int, int] | None:
        """Dot column/row of a data point (row 0 at the top); None if not finite."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return None
        fx = (x - self.x0) / (self.x1 - self.x0)
        fy = (y - self.y0) / (self.y1 - self.y0)
        col = round(fx * (self.dots_x - 1))
        row = round((1.0 - fy) * (self.dots_y - 1))
        return col, row

    def set_dot(self, col: int, row: int, style: str) -> None:
        if 0 <= col < self.dots_x and 0 <= row < self.dots_y:
            cx, cy = col // 2, row // 4
            self._bits[cy][cx] |= _DOT_BITS[col % 2][row % 4]
            self._style[cy][cx] = style

    def line(self, a: tuple[int, int], b: tuple[int, int], style: str) -> None:
        """Bresenham between two dots, clipped dot by dot."""
        (c0, r0), (c1, r1) = a, b
        # a wild outlier would make a huge loop: clamp far-off points first
        lim = 4 * (self.dots_x + self.dots_y)
        c0, c1 = max(-lim, min(lim, c0)), max(-lim, min(lim, c1))
        r0, r1 = max(-lim, min(lim, r0)), max(-lim, min(lim, r1))
        nx, ny = self.dots_x, self.dots_y
        bits, styles = self._bits, self._style
        dc, dr = abs(c1 - c0), -abs(r1 - r0)
        sc = 1 if c0 < c1 else -1
        sr = 1 if r0 < r1 else -1
        err = dc + dr
        while True:
            if 0 <= c0 < nx and 0 <= r0 < ny:
                cy = r0 >> 2
                cx = c0 >> 1
                bits[cy][cx] |= _DOT_BITS[c0 & 1][r0 & 3]
                styles[cy][cx] = style
            if c0 == c1 and r0 == r1:
                break
            e2 = 2 * err
            if e2 >= dr:
                err += dr
                c0 += sc
            if e2 <= dc:
                err += dc
                r0 += sr

    def plot(self, series: Series) -> None:
        """Draw a polyline through the finite points; a NaN/inf point breaks it."""
        sx = (self.dots_x - 1) / (self.x1 - self.x0)
        sy = (self.dots_y - 1) / (self.y1 - self.y0)
        x0, y1 = self.x0, self.y1
        isfinite = math.isfinite
        prev: tuple[int, int] | None = None
        for x, y in zip(series.xs, series.ys, strict=False):
            if not (isfinite(x) and isfinite(y)):
                prev = None
                continue
            p = (round((x - x0) * sx), round((y1 - y) * sy))
            self.line(prev if prev is not None else p, p, series.style)
            prev = p

    def hline(self, y: float, style: str) -> None:
        """A dotted horizontal reference line (e.g. zero) under the data."""
        p = self.to_dot(self.x0, y)
        if p is None or not 0 <= p[1] < self.dots_y:
            return
        for col in range(0, self.dots_x, 4):
            self.set_dot(col, p[1], style)

    def marker(self, x: float, y: float, char: str, style: str) -> None:
        """A character at the cell of a data point, over the dots."""
        p = self.to_dot(x, y)
        if p is None:
            return
        cx, cy = p[0] // 2, p[1] // 4
        if 0 <= cx < self.width and 0 <= cy < self.height:
            self._chars[(cx, cy)] = (char, style)

    def lines(self) -> list[Text]:
        out: list[Text] = []
        for cy in range(self.height):
            text = Text(no_wrap=True, overflow="crop")
            for cx in range(self.width):
                if (cx, cy) in self._chars:
                    ch, st = self._chars[(cx, cy)]
                    text.append(ch, st)
                    continue
                bits = self._bits[cy][cx]
                if bits:
                    text.append(chr(_BRAILLE_BASE + bits), self._style[cy][cx] or "")
                else:
                    text.append(" ")
            out.append(text)
        return out


def symmetric_range(values: Sequence[float], floor: float) -> tuple[float, float]:
    """A ``(-a, a)`` range covering the finite values, never narrower than ``floor``.

    The half-span is rounded up to a 1-2-5 step so the axis does not breathe with
    every new sample.
    """
    m = max((abs(v) for v in values if math.isfinite(v)), default=0.0)
    a = max(floor, m * 1.1)
    return (-nice_ceil(a), nice_ceil(a))


def nice_ceil(value: float) -> float:
    """Smallest of 1, 2, 2.5, 5 × 10^k that is ≥ ``value`` (value > 0)."""
    if not math.isfinite(value) or value <= 0:
        return 1.0
    exp = math.floor(math.log10(value))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * 10**exp >= value - 1e-12:
            return m * 10**exp
    return 10.0 ** (exp + 1)
