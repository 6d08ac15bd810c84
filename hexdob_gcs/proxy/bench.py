"""Benchmark of the fault proxy: core speed, forwarding throughput and CPU, added latency.

::

    python -m hexdob_gcs.proxy.bench --json out/proxy-bench.json

1. **core**: frames/s through :class:`~hexdob_gcs.proxy.core.ProxyCore` alone (split,
   decide, schedule, release), per profile, no I/O.
2. **throughput**: ``hexdob-gcs proxy`` (the CLI, in its own process, clean profile)
   between two UDP sockets of this process on loopback; frames are sent one per datagram
   with a window of datagrams in flight (so no socket buffer overflows), and the proxy
   process's CPU time comes from ``/proc/PID/stat``.
3. **latency**: one frame at a time (send, wait for it), sender → receiver directly and
   through the proxy; the added latency is the difference of the two distributions.
4. **paced**: the proxy's CPU share at a steady 250 and 1000 frames/s (telemetry rates).

Numbers depend on the machine and its load: compare ratios, run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import select
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.link.codec import MavCodec
from hexdob_gcs.proxy.core import ProxyCore
from hexdob_gcs.proxy.profile import load_profile

REPO = Path(__file__).resolve().parents[2]


def _frames(n: int) -> list[bytes]:
    codec = MavCodec(1, 1)
    mav = codec.mav
    out = []
    for i in range(n):
        if i % 4 == 0:
            m = mav.highres_imu_encode(i * 1000, 0.1, 0.2, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7)
        elif i % 4 == 1:
            m = mav.local_position_ned_encode(i, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
        elif i % 4 == 2:
            m = mav.attitude_quaternion_encode(i, 1.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03)
        else:
            m = mav.attitude_encode(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        out.append(codec.pack(m))
    return out


def bench_core(n: int, profiles: list[str]) -> list[dict[str, Any]]:
    frames = _frames(n)
    rows = []
    for name in profiles:
        core = ProxyCore(load_profile(name), 1)
        t0 = time.perf_counter()
        for i, f in enumerate(frames):
            t = i * 0.001
            core.feed("downlink", t, f)
            core.pop_due("downlink", t)
        core.pop_due("downlink", math.inf)
        dt = time.perf_counter() - t0
        rows.append({"profile": name, "frames": n, "frames_per_s": n / dt, "us_per_frame": dt / n * 1e6})
    return rows


class _ProxyProcess:
    """``hexdob-gcs proxy`` in a subprocess, udpin on both sides; the ports come from its ready line."""

    def __init__(self, profile: str = "clean") -> None:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hexdob_gcs", "proxy", "--listen", "udpin:127.0.0.1:0", "--vehicle",
             "udpin:127.0.0.1:0", "--profile", profile, "--json", "--stats-interval-s", "0", "--log-level", "WARNING"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=str(REPO))
        assert self.proc.stderr is not None
        line = ""
        deadline = time.monotonic() + 30
        while "the app connects with" not in line:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError(f"proxy did not start: {line}")
            line = self.proc.stderr.readline()
        ports = re.findall(r"udpout:127\.0\.0\.1:(\d+)", line)
        self.app_port, self.vehicle_port = int(ports[0]), int(ports[1])

    def cpu_s(self) -> float:
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stop(self) -> dict[str, Any]:
        self.proc.send_signal(2)
        out, _ = self.proc.communicate(timeout=30)
        return dict(json.loads(out)) if out.strip() else {}


def _sockets(vehicle_port: int, app_port: int) -> tuple[socket.socket, socket.socket]:
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    veh.connect(("127.0.0.1", vehicle_port))
    app = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    app.bind(("127.0.0.1", 0))
    app.connect(("127.0.0.1", app_port))
    return veh, app


def _heartbeat() -> bytes:
    codec = MavCodec(1, 1)
    return codec.pack(codec.mav.heartbeat_encode(13, 12, 1, 0, 3))


def _is_heartbeat(data: bytes) -> bool:
    return len(data) > 9 and data[0] == 0xFD and data[7] == data[8] == data[9] == 0


def _introduce(veh: socket.socket, app: socket.socket) -> None:
    """Both sides speak (heartbeats) so the proxy learns them; wait until one gets through.

    The measuring loops skip heartbeats, so a late introduction frame is never counted.
    """
    hb = _heartbeat()
    app.send(hb)
    for _ in range(100):
        veh.send(hb)
        r, _, _ = select.select([app], [], [], 0.1)
        if r:
            app.recv(65536)
            return
    raise RuntimeError("no frame made it through the proxy")


def _recv_frame(app: socket.socket) -> bytes:
    while True:
        data = app.recv(65536)
        if not _is_heartbeat(data):
            return data


def bench_throughput(n: int, window: int) -> dict[str, Any]:
    frames = _frames(n)
    px = _ProxyProcess("clean")
    veh, app = _sockets(px.vehicle_port, px.app_port)
    try:
        _introduce(veh, app)
        veh.setblocking(True)
        app.settimeout(2.0)
        cpu0, t0 = px.cpu_s(), time.perf_counter()
        sent = got = 0
        while got < n:
            while sent < n and sent - got < window:
                veh.send(frames[sent])
                sent += 1
            try:
                _recv_frame(app)
            except TimeoutError:
                break  # lost on loopback (should not happen with the window)
            got += 1
        dt, cpu = time.perf_counter() - t0, px.cpu_s() - cpu0
    finally:
        veh.close()
        app.close()
        stats = px.stop()
    return {"frames": n, "received": got, "window": window, "wall_s": dt, "frames_per_s": got / dt,
            "proxy_cpu_s": cpu, "proxy_cpu_share": cpu / dt, "cpu_us_per_frame": cpu / max(got, 1) * 1e6,
            "proxy_frames_out": stats.get("downlink", {}).get("frames_out")}


def bench_paced(rate_hz: float, duration_s: float) -> dict[str, Any]:
    """CPU of the proxy at a steady telemetry-like rate (frames/s), clean profile."""
    frames = _frames(256)
    px = _ProxyProcess("clean")
    veh, app = _sockets(px.vehicle_port, px.app_port)
    try:
        _introduce(veh, app)
        app.setblocking(False)
        n = int(rate_hz * duration_s)
        cpu0, t0 = px.cpu_s(), time.perf_counter()
        got = 0
        for i in range(n):
            veh.send(frames[i % len(frames)])
            while True:
                try:
                    app.recv(65536)
                    got += 1
                except BlockingIOError:
                    break
            delay = t0 + (i + 1) / rate_hz - time.perf_counter()
            if delay > 0:
                time.sleep(delay)  # pacing the load, not synchronisation
        dt, cpu = time.perf_counter() - t0, px.cpu_s() - cpu0
    finally:
        veh.close()
        app.close()
        px.stop()
    return {"rate_hz": rate_hz, "frames": n, "wall_s": dt, "proxy_cpu_share": cpu / dt,
            "cpu_us_per_frame": cpu / n * 1e6, "received": got}


def _one_way(veh: socket.socket, app: socket.socket, frames: list[bytes], n: int) -> np.ndarray:
    lat = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        veh.send(frames[i % len(frames)])
        _recv_frame(app)
        lat[i] = (time.perf_counter_ns() - t0) / 1e3
    return lat


def bench_latency(n: int) -> dict[str, Any]:
    frames = _frames(64)
    # direct: sender -> receiver with no proxy in between
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    a.connect(b.getsockname())
    b.settimeout(2.0)
    direct = _one_way(a, b, frames, n)
    a.close()
    b.close()
    px = _ProxyProcess("clean")
    veh, app = _sockets(px.vehicle_port, px.app_port)
    try:
        _introduce(veh, app)
        app.settimeout(2.0)
        via = _one_way(veh, app, frames, n)
    finally:
        veh.close()
        app.close()
        px.stop()

    def q(x: np.ndarray) -> dict[str, float]:
        return {"p50_us": float(np.percentile(x, 50)), "p99_us": float(np.percentile(x, 99)),
                "max_us": float(x.max())}

    return {"samples": n, "direct": q(direct), "proxy": q(via),
            "added_p50_us": float(np.percentile(via, 50) - np.percentile(direct, 50)),
            "added_p99_us": float(np.percentile(via, 99) - np.percentile(direct, 99))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hexdob_gcs.proxy.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=50000, help="frames for the core and throughput runs")
    p.add_argument("--latency-samples", type=int, default=5000)
    p.add_argument("--window", type=int, default=32, help="datagrams in flight in the throughput run")
    p.add_argument("--paced-s", type=float, default=5.0,
                   help="seconds of steady 250 and 1000 frames/s traffic for the CPU figure (0 = skip)")
    p.add_argument("--json", metavar="PATH", help="write the results here")
    args = p.parse_args(argv)
    core = bench_core(args.frames, ["clean", "loss30", "loss30-jitter", "bursty", "corrupt"])
    thr = bench_throughput(args.frames, args.window)
    lat = bench_latency(args.latency_samples)
    paced = [bench_paced(r, args.paced_s) for r in (250.0, 1000.0)] if args.paced_s > 0 else []
    print("core (no I/O):")
    print(f"  {'profile':<16}{'frames/s':>12}{'us/frame':>10}")
    for r in core:
        print(f"  {r['profile']:<16}{r['frames_per_s']:>12.0f}{r['us_per_frame']:>10.2f}")
    print(f"forwarding, clean, loopback UDP, one frame per datagram, window {thr['window']}:")
    print(f"  {thr['frames_per_s']:.0f} frames/s, proxy CPU {thr['proxy_cpu_share'] * 100:.0f} % of a core "
          f"({thr['cpu_us_per_frame']:.1f} us/frame), {thr['received']}/{thr['frames']} received")
    print(f"one-way latency over loopback, {lat['samples']} frames one at a time (us):")
    print(f"  {'':<10}{'p50':>8}{'p99':>8}{'max':>9}")
    for k in ("direct", "proxy"):
        print(f"  {k:<10}{lat[k]['p50_us']:>8.1f}{lat[k]['p99_us']:>8.1f}{lat[k]['max_us']:>9.1f}")
    print(f"  added by the proxy: p50 {lat['added_p50_us']:.1f} us, p99 {lat['added_p99_us']:.1f} us")
    for r in paced:
        print(f"steady {r['rate_hz']:.0f} frames/s for {r['wall_s']:.1f} s: proxy CPU "
              f"{r['proxy_cpu_share'] * 100:.1f} % of a core ({r['cpu_us_per_frame']:.1f} us/frame)")
    doc = {"core": core, "throughput": thr, "latency": lat, "paced": paced, "cpu_count": os.cpu_count()}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
