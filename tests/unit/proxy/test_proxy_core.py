"""The sans-IO fault core: each fault's rate over many frames, determinism, blackouts, clocks.

Tolerances are 4.5 standard deviations of the binomial (or the stated estimator) for the
fixed seeds used, so they hold for these seeds and would flag a wrong model, not noise.
The measured figures are printed (``-s``) for the report.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from hexdob_gcs.proxy.core import LogHistogram, ProxyCore, Release
from hexdob_gcs.proxy.framing import split_all
from hexdob_gcs.proxy.profile import builtin_profiles, load_profile, profile_from_dict

N = 20000
DT_S = 0.004  # 250 frames/s, like the SITL's telemetry
SEEDS = (1, 2, 3)


def _run(profile: Any, frames: list[bytes], seed: int = 1, direction: str = "downlink",
         dt_s: float = DT_S) -> tuple[ProxyCore, list[Release], list[list[Release]]]:
    """Feed the frames at dt_s spacing; return the core, all releases in order, per-frame schedules."""
    prof = profile if not isinstance(profile, dict) else profile_from_dict(profile)
    core = ProxyCore(load_profile(prof), seed)
    per_frame = [core.feed(direction, i * dt_s, f) for i, f in enumerate(frames)]
    out = core.pop_due(direction, math.inf)
    return core, out, per_frame


def _tol(p: float, n: int) -> float:
    return 4.5 * math.sqrt(max(p * (1 - p), 1e-12) / n)


@pytest.fixture(scope="module")
def frames() -> list[bytes]:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    mav = mavlink2.MAVLink(None, 1, 1)
    out = []
    for i in range(N):
        out.append(mav.attitude_encode(1000 + 4 * i, 0.1, 0.2, 0.3, 0.0, 0.0, float(i)).pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def _index(data: bytes) -> int:
    """Frame number from the yawspeed field (set to i above)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    return int(mavlink2.MAVLink(None).decode(bytearray(data)).yawspeed)


def _overtakers(order: list[int]) -> int:
    """Frames released before some frame that arrived earlier (suffix minimum, O(n))."""
    suffix_min = np.minimum.accumulate(np.asarray(order)[::-1])[::-1]
    return int(np.count_nonzero(np.asarray(order) > suffix_min))


def test_clean_forwards_every_byte_at_once_in_order(frames: list[bytes]) -> None:
    core, out, _ = _run("clean", frames[:2000])
    assert [r.data for r in out] == frames[:2000]
    assert all(r.release_s == pytest.approx(i * DT_S) for i, r in enumerate(out))
    s = core.stats()["downlink"]
    assert s["frames_in"] == 2000 and s["dropped_total"] == 0 and s["delayed"] == 0 and s["delay_p99_ms"] == 0.0


@pytest.mark.parametrize("p", [0.1, 0.3])
def test_independent_loss_rate(frames: list[bytes], p: float) -> None:
    for seed in SEEDS:
        core, out, _ = _run({"both": {"loss": p}}, frames, seed)
        lost = core.stats()["downlink"]["dropped"]["loss"]
        rate = lost / N
        print(f"loss p={p} seed={seed}: measured {rate:.4f}")
        assert abs(rate - p) < _tol(p, N)
        assert len(out) == N - lost
        # losses are independent: the chance of losing a frame right after a loss is p too
        kept = {_index(r.data) for r in out}
        after_loss = [i + 1 not in kept for i in range(N - 1) if i not in kept]
        assert abs(np.mean(after_loss) - p) < _tol(p, len(after_loss))


def test_gilbert_elliott_loss_rate_and_burst_length(frames: list[bytes]) -> None:
    p_gb, p_bg = 0.01, 0.08
    for seed in SEEDS:
        core, out, _ = _run({"both": {"burst_p_good_bad": p_gb, "burst_p_bad_good": p_bg,
                                      "burst_loss_bad": 1.0}}, frames, seed)
        kept = np.zeros(N, bool)
        kept[[_index(r.data) for r in out]] = True
        rate = 1 - kept.mean()
        pi_bad = p_gb / (p_gb + p_bg)
        # runs of consecutive losses: geometric with mean 1/p_bg
        edges = np.flatnonzero(np.diff(np.r_[1, kept.astype(int), 1]))
        runs = edges[1::2] - edges[::2]
        print(f"bursty seed={seed}: loss {rate:.4f} (model {pi_bad:.4f}), mean burst {runs.mean():.2f} "
              f"frames (model {1 / p_bg:.2f}), {len(runs)} bursts")
        # loss rate of a Markov chain: variance inflated by the burst length, ~ (1+rho)/(1-rho)
        rho = 1 - p_gb - p_bg
        assert abs(rate - pi_bad) < 4.5 * math.sqrt(pi_bad * (1 - pi_bad) * (1 + rho) / (1 - rho) / N)
        assert abs(runs.mean() - 1 / p_bg) < 4.5 * math.sqrt(1 - p_bg) / p_bg / math.sqrt(len(runs))
        assert core.stats()["downlink"]["dropped"]["burst"] == N - kept.sum()


def test_bursty_profile_loses_about_ten_percent(frames: list[bytes]) -> None:
    core, _, _ = _run("bursty", frames, 4)
    rate = core.stats()["downlink"]["dropped"]["burst"] / N
    print(f"bursty profile: {rate:.4f}")
    assert 0.06 < rate < 0.14


@pytest.mark.parametrize("dist", ["uniform", "normal"])
def test_delay_and_jitter(frames: list[bytes], dist: str) -> None:
    d, j = 0.050, 0.020
    core, out, sched = _run({"both": {"delay_s": d, "jitter_s": j, "jitter_dist": dist,
                                      "preserve_order": False}}, frames, 2)
    delays = np.array([s[0].release_s - i * DT_S for i, s in enumerate(sched)])
    print(f"{dist} jitter: mean {delays.mean() * 1e3:.2f} ms, std {delays.std() * 1e3:.2f} ms, "
          f"min {delays.min() * 1e3:.2f}, max {delays.max() * 1e3:.2f}")
    if dist == "uniform":
        assert delays.min() >= d - j - 1e-9 and delays.max() <= d + j + 1e-9
        sd = j / math.sqrt(3)
    else:
        sd = j
        assert delays.min() >= 0.0
    assert abs(delays.mean() - d) < 4.5 * sd / math.sqrt(N)
    assert abs(delays.std() - sd) < 0.03 * sd
    s = core.stats()["downlink"]
    # the reported percentiles are those of the applied delays (log bins 1 % wide)
    assert s["delay_p50_ms"] == pytest.approx(np.percentile(delays, 50) * 1e3, rel=0.015)
    assert s["delay_p99_ms"] == pytest.approx(np.percentile(delays, 99) * 1e3, rel=0.015)
    assert s["delayed"] == int(np.count_nonzero(delays > 0))  # normal jitter clips a few at 0
    # jitter of +-20 ms on frames 4 ms apart reorders; the count matches the output order
    order = [_index(r.data) for r in out]
    overtakers = _overtakers(order)
    assert s["reordered"] == overtakers > N // 4


def test_preserve_order_keeps_fifo_under_jitter(frames: list[bytes]) -> None:
    core, out, _ = _run({"both": {"delay_s": 0.05, "jitter_s": 0.02}}, frames, 2)
    assert [_index(r.data) for r in out] == list(range(N))
    times = [r.release_s for r in out]
    assert all(a <= b for a, b in zip(times, times[1:], strict=False))
    assert core.stats()["downlink"]["reordered"] == 0


def test_duplication(frames: list[bytes]) -> None:
    p, copy_s = 0.05, 0.010
    for seed in SEEDS:
        core, out, sched = _run({"both": {"duplicate": p, "duplicate_delay_s": copy_s}}, frames, seed)
        dup = [s for s in sched if len(s) == 2]
        rate = len(dup) / N
        print(f"duplicate p={p} seed={seed}: {rate:.4f}")
        assert abs(rate - p) < _tol(p, N)
        assert all(a.data == b.data and b.copy and b.release_s == pytest.approx(a.release_s + copy_s) for a, b in dup)
        assert core.stats()["downlink"]["duplicated"] == len(dup) and len(out) == N + len(dup)


def test_reordering_hold_back(frames: list[bytes]) -> None:
    p = 0.02
    for seed in SEEDS:
        core, out, sched = _run({"both": {"reorder": p, "reorder_hold_s": 0.02}}, frames, seed)
        held = sum(1 for i, s in enumerate(sched) if s[0].release_s > i * DT_S)
        s = core.stats()["downlink"]
        print(f"reorder p={p} seed={seed}: held {held / N:.4f}, overtaking {s['reordered']}")
        assert abs(held / N - p) < _tol(p, N) and s["reorder_held"] == held
        order = [_index(r.data) for r in out]
        # a held frame waits 20 ms = 5 frame slots: the 4 frames after it overtake it (the
        # 5th is released at the same instant, after it); fewer when held frames overlap
        overtakers = _overtakers(order)
        assert s["reordered"] == overtakers and 0.9 * 4 * held <= overtakers <= 4 * held


def test_corruption_rate_and_every_corrupted_frame_fails_pymavlinks_crc(
        frames: list[bytes], pymavlink_rx: Callable[[], Any]) -> None:
    p = 0.05
    for seed in SEEDS:
        core, out, _ = _run({"both": {"corrupt": p, "corrupt_bits": 3}}, frames, seed)
        s = core.stats()["downlink"]
        rx = pymavlink_rx()
        kinds = [m.get_type() for r in out for m in rx.parse_buffer(r.data) or []]
        bad = kinds.count("BAD_DATA")
        print(f"corrupt p={p} seed={seed}: {s['corrupted'] / N:.4f}, pymavlink rejected {bad}")
        assert abs(s["corrupted"] / N - p) < _tol(p, N)
        assert bad == s["corrupted"] and kinds.count("ATTITUDE") == N - bad
        assert s["corrupted_bits"] == 3 * s["corrupted"]
        # nothing is dropped or delayed here, so the n-th release is the n-th frame
        flips = sum(bin(a ^ b).count("1") for r, f in zip(out, frames, strict=True) for a, b in zip(r.data, f, strict=True))
        assert flips == s["corrupted_bits"]


def test_per_byte_corruption_rate(frames: list[bytes], pymavlink_rx: Callable[[], Any]) -> None:
    rate = 0.002
    core, out, _ = _run({"both": {"corrupt_byte_rate": rate}}, frames, 5)
    s = core.stats()["downlink"]
    regions = np.array([u.crc_start + 2 - u.header_len for f in frames for u in split_all(f)])
    p_frame = float(np.mean(1 - (1 - rate) ** regions))
    nbytes = int(regions.sum())
    print(f"byte rate {rate}: {s['corrupted'] / N:.4f} of frames (model {p_frame:.4f}), "
          f"{s['corrupted_bits'] / nbytes:.5f} flips per byte")
    assert abs(s["corrupted"] / N - p_frame) < _tol(p_frame, N)
    assert abs(s["corrupted_bits"] / nbytes - rate) < 4.5 * math.sqrt(rate / nbytes)
    rx = pymavlink_rx()
    bad = sum(m.get_type() == "BAD_DATA" for r in out for m in rx.parse_buffer(r.data) or [])
    assert bad == s["corrupted"]


def test_same_seed_same_output_other_seed_other_output(frames: list[bytes]) -> None:
    prof = load_profile("loss30-jitter", {"both.duplicate": 0.05, "both.corrupt": 0.05, "both.reorder": 0.02,
                                          "both.burst_p_good_bad": 0.01, "both.burst_p_bad_good": 0.1})

    def run(seed: int) -> tuple[list[tuple[float, bytes]], dict[str, Any]]:
        core = ProxyCore(prof, seed)
        for i, f in enumerate(frames[:5000]):
            core.feed("downlink", i * DT_S, f)
            core.feed("uplink", i * DT_S, f)
        out = [(r.release_s, r.data) for d in ("uplink", "downlink") for r in core.pop_due(d, math.inf)]
        return out, core.stats()

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a[0] != c[0]
    # uplink and downlink draw from their own streams: same input, different fates
    core = ProxyCore(prof, 7)
    up = [bool(core.feed("uplink", 0.0, f)) for f in frames[:2000]]
    down = [bool(core.feed("downlink", 0.0, f)) for f in frames[:2000]]
    assert up != down


def test_each_fault_has_its_own_stream_so_loss_patterns_match(frames: list[bytes]) -> None:
    _, a, _ = _run("loss30", frames, 9)
    _, b, _ = _run("loss30-jitter", frames, 9)
    assert sorted(_index(r.data) for r in a) == sorted(_index(r.data) for r in b)


def test_seeding_with_a_generator_is_repeatable(frames: list[bytes]) -> None:
    prof = load_profile("loss30")
    outs = []
    for _ in range(2):
        core = ProxyCore(prof, np.random.default_rng(42))
        outs.append([bool(core.feed("downlink", 0.0, f)) for f in frames[:3000]])
    assert outs[0] == outs[1]


def test_blackout_on_the_proxy_clock(frames: list[bytes]) -> None:
    core = ProxyCore(load_profile({"uplink": {"blackouts": [[1.0, 0.5]]}}), 1, start_s=10.0)
    fed = [(10.0 + i * 0.01, f) for i, f in enumerate(frames[:300])]
    passed_up = [bool(core.feed("uplink", t, f)) for t, f in fed]
    passed_down = [bool(core.feed("downlink", t, f)) for t, f in fed]
    assert passed_up == [not (11.0 <= t < 11.5) for t, _ in fed]
    assert all(passed_down)
    assert core.stats()["uplink"]["dropped"]["blackout"] == 50


def test_blackout_on_the_vehicle_clock_follows_time_boot_ms(frames: list[bytes], packer: Callable[..., Any]) -> None:
    core = ProxyCore(load_profile({"clock": "vehicle", "both": {"blackouts": [[2.0, 1.0]]}}), 1)
    p = packer()
    gcs = packer(255, 190)
    down, up = [], []
    for k in range(500):  # vehicle time runs 10x faster than proxy time (a sped-up SITL)
        ms = 5000 + 10 * k
        down.append((ms, bool(core.feed("downlink", k * 0.001, p.attitude(ms)))))
        up.append((ms, bool(core.feed("uplink", k * 0.001, gcs.heartbeat()))))
    assert core.vehicle_origin_ms == 5000
    assert [ok for _, ok in down] == [not (7000 <= ms < 8000) for ms, _ in down]
    assert [ok for _, ok in up] == [not (7000 <= ms < 8000) for ms, _ in up]  # uplink on the same clock


def test_vehicle_clock_survives_a_reboot_and_ignores_late_frames(packer: Callable[..., Any]) -> None:
    core = ProxyCore(load_profile("clean"), 1)
    p = packer()
    for ms in (100_000, 101_000, 100_500, 102_000):  # 100_500 arrives late
        core.feed("downlink", 0.0, p.attitude(ms))
    assert core.vehicle_time_s == pytest.approx(2.0)
    core.feed("downlink", 0.0, p.attitude(50))  # rebooted: time_boot_ms starts again
    core.feed("downlink", 0.0, p.attitude(1050))
    assert core.vehicle_reboots == 1 and core.vehicle_time_s == pytest.approx(3.0)
    other = packer(2, 1)  # another system's clock is not the vehicle's
    core.feed("downlink", 0.0, other.attitude(9_999_999))
    assert core.vehicle_time_s == pytest.approx(3.0)


def test_runtime_blackout_and_profile_switch(frames: list[bytes]) -> None:
    core = ProxyCore(load_profile("clean"), 1)
    core.blackout(1.0, 0.5, "downlink")
    fate = [(t, bool(core.feed(d, t, frames[0]))) for t in np.arange(0.0, 2.0, 0.01) for d in ("downlink",)]
    assert [ok for _, ok in fate] == [not (1.0 <= t < 1.5) for t, _ in fate]
    with pytest.raises(ValueError, match="positive"):
        core.blackout(0.0, -1.0)
    with pytest.raises(ValueError, match="direction"):
        core.blackout(0.0, 1.0, "sideways")
    core.set_profile(load_profile("loss30"))
    kept = sum(bool(core.feed("uplink", 3.0, f)) for f in frames[:4000])
    assert abs(1 - kept / 4000 - 0.3) < _tol(0.3, 4000)
    assert core.stats()["downlink"]["dropped"]["blackout"] == 50  # counters carried over


def test_garbage_truncations_and_mutations_never_raise_and_are_counted(frames: list[bytes]) -> None:
    rnd = random.Random(99)
    corpus: list[bytes] = []
    for _ in range(3000):
        f = bytearray(rnd.choice(frames[:100]))
        kind = rnd.randrange(5)
        if kind == 0:
            corpus.append(bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 400))))
        elif kind == 1:
            corpus.append(bytes(f[: rnd.randrange(len(f))]))
        elif kind == 2:
            f[rnd.randrange(len(f))] = rnd.getrandbits(8)
            corpus.append(bytes(f))
        elif kind == 3:
            corpus.append(bytes(f) * rnd.randint(1, 5) + bytes([0xFD, 0xFE]) * rnd.randint(0, 3))
        else:
            corpus.append(bytes([rnd.choice([0xFD, 0xFE])]) + bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 300))))
    total = sum(map(len, corpus))
    for name in builtin_profiles():
        for stream in (False, True):
            core = ProxyCore(load_profile(name), 3, stream={"uplink": stream, "downlink": stream})
            for i, chunk in enumerate(corpus):
                core.feed("uplink", i * 0.01, chunk)
                core.feed("downlink", i * 0.01, chunk)
            core.flush("uplink", 100.0)
            out = core.pop_due("uplink", math.inf)
            s = core.stats()["uplink"]
            assert s["bytes_in"] + s["garbage_bytes_in"] == total, name
            if name == "clean":
                assert b"".join(r.data for r in out) == b"".join(corpus)  # forwarded untouched
            assert s["garbage_bytes_in"] > 0 and s["frames_in"] > 0


def test_log_histogram_quantiles_are_within_one_percent() -> None:
    rng = np.random.default_rng(0)
    x = np.r_[np.zeros(100), rng.lognormal(-3, 1, 5000)]
    h = LogHistogram()
    for v in x:
        h.add(float(v))
    for q in (0.5, 0.9, 0.99):
        assert h.quantile(q) == pytest.approx(np.quantile(x, q, method="inverted_cdf"), rel=0.011)
    assert LogHistogram().quantile(0.5) == 0.0 and h.max == pytest.approx(x.max())
