"""The one progress class of the long commands (hexdob_gcs.progress): the time left from the
work done so far, a bar redrawn in place on a terminal, plain lines at most every 10 s or
10 % elsewhere. A clock is injected: no sleeps."""

from __future__ import annotations

import io

import pytest

from hexdob_gcs.progress import Progress, clock_text


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Tty(io.StringIO):
    encoding = "utf-8"

    def isatty(self) -> bool:
        return True


def test_the_time_left_is_the_mean_per_run_times_the_runs_left() -> None:
    clk, out = Clock(), io.StringIO()
    p = Progress(4, stream=out, clock=clk)
    assert p.left_s() != p.left_s()  # NaN: nothing done yet
    p.start("a")
    clk.t += 60
    p.advance("ok")
    assert p.per_unit_s() == pytest.approx(60.0)
    assert p.left_s() == pytest.approx(180.0)
    p.start("b")
    clk.t += 30  # half-way through b by the mean: 150 s left, never less than the 2 runs not begun
    assert p.left_s() == pytest.approx(150.0)
    clk.t += 100  # b overran: still the two runs after it
    assert p.left_s() == pytest.approx(120.0)
    assert clock_text(492) == "0:08:12" and clock_text(float("nan")) == "-:--:--"


def test_runs_of_different_lengths_are_weighed_by_their_work() -> None:
    clk = Clock()
    p = Progress(3, total_work=10.0, stream=io.StringIO(), clock=clk)
    p.start("short", work=1.0)
    clk.t += 10
    p.advance()
    # 10 s for one unit; 9 units left (a 1-unit and an 8-unit run)
    assert p.left_s() == pytest.approx(90.0)
    assert p.fraction() == pytest.approx(0.1)


def test_skipped_work_counts_in_the_bar_not_in_the_rate() -> None:
    clk = Clock()
    p = Progress(1, total_work=1000.0, stream=io.StringIO(), clock=clk)
    p.start("log_3.bin", work=1000.0)
    p.skip(500.0)  # a resumed .part
    clk.t += 5
    p.update(600.0)
    assert p.fraction() == pytest.approx(0.6)
    assert p.per_unit_s() == pytest.approx(5.0 / 100.0)
    assert p.left_s() == pytest.approx(20.0)


def test_a_terminal_gets_one_line_redrawn_in_place() -> None:
    clk, out = Clock(), Tty()
    p = Progress(24, stream=out, clock=clk, width=100)
    for i in range(6):
        p.start(f"run {i}")
        clk.t += 10
        p.advance()
    p.start("radio40 dob seed 1")
    text = out.getvalue()
    assert "\n" not in text and text.count("\r") == 13
    last = text.rsplit("\r", 1)[1]
    assert last.startswith("[ 7/24] radio40 dob seed 1  ") and "█" in last and "░" in last
    assert last.endswith("0:03:00 left\x1b[K")
    p.message("bench: run 6 failed: boom")
    assert "\r\x1b[Kbench: run 6 failed: boom\n" in out.getvalue()
    p.done()
    assert out.getvalue().endswith("\n")


def test_a_long_label_is_cut_so_the_time_left_stays_on_the_line() -> None:
    clk, out = Clock(), Tty()
    p = Progress(2, stream=out, clock=clk, width=60)
    p.start("x" * 200)
    line = out.getvalue().rsplit("\r", 1)[1].removesuffix("\x1b[K")
    assert len(line) <= 59 and line.endswith("left")


def test_plain_lines_at_most_every_10_s_or_10_per_cent() -> None:
    clk, out = Clock(), io.StringIO()
    p = Progress(1000, stream=out, clock=clk)
    for _ in range(1000):  # 1000 quick flights: 0.05 s each, 50 s in all
        clk.t += 0.05
        p.advance()
    p.done()
    lines = out.getvalue().splitlines()
    # nothing in the first 10 s (20 %), then one line per 10 % (the 10 s come every 20 %), and the last
    assert 8 <= len(lines) <= 10, lines
    assert lines[-1] == "[1000/1000] done in 0:00:50"
    assert "left (" in lines[3] and "%" in lines[3]


def test_plain_lines_every_10_s_when_the_work_is_slow() -> None:
    clk, out = Clock(), io.StringIO()
    p = Progress(1, total_work=3600.0, stream=out, clock=clk)
    p.start("soak loss10", work=3600.0)
    for t in range(1, 101):  # 100 s of wall time, 1 s a window: 2.8 % done
        clk.t += 1.0
        p.update(float(t))
    lines = out.getvalue().splitlines()
    assert len(lines) == 10  # every 10 s (no line at 0 %)
    assert lines[-1].startswith("[1/1] soak loss10") and "0:58:20 left" in lines[-1]  # 1 s a unit, 3500 left


def test_a_quick_command_prints_no_plain_progress() -> None:
    clk, out = Clock(), io.StringIO()
    p = Progress(3, stream=out, clock=clk)
    for _ in range(3):
        p.start("x")
        clk.t += 3.0
        p.advance()
    p.done()
    assert out.getvalue() == ""  # 9 s in all: under the first 10 s


def test_disabled_prints_nothing_and_no_output_without_a_start() -> None:
    out = io.StringIO()
    p = Progress(3, stream=out, enabled=False)
    p.start("a")
    p.advance()
    p.done()
    assert out.getvalue() == ""
    q = Progress(3, stream=out)
    q.start("reading bad.tlog")
    q.close()  # it stopped at once (an error line follows): nothing was shown, nor a "done" line
    q.done()
    assert out.getvalue() == ""


def test_an_ascii_stream_gets_an_ascii_bar() -> None:
    class AsciiTty(Tty):
        encoding = "ascii"

    out = AsciiTty()
    p = Progress(2, stream=out, clock=Clock(), width=80)
    p.start("a")
    p.advance()
    assert "#" * 10 + "." * 10 in out.getvalue()
