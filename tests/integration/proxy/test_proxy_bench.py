"""The proxy benchmark command runs end to end (small sizes) and writes its JSON; bounds are generous."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hexdob_gcs.proxy.bench import main

pytestmark = [pytest.mark.timeout(120)]


def test_bench_command_measures_core_throughput_and_latency(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    assert main(["--frames", "3000", "--latency-samples", "300", "--paced-s", "0.5", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert {r["profile"] for r in doc["core"]} == {"clean", "loss30", "loss30-jitter", "bursty", "corrupt"}
    assert all(r["frames_per_s"] > 1000 for r in doc["core"])
    thr = doc["throughput"]
    assert thr["received"] == thr["frames"] == 3000
    assert thr["proxy_frames_out"] >= 3001  # + the introduction heartbeat(s)
    assert thr["proxy_cpu_s"] > 0.0
    lat = doc["latency"]
    assert lat["proxy"]["p50_us"] > lat["direct"]["p50_us"] > 0.0
    assert lat["added_p50_us"] < 50_000  # a loaded machine, generous: the proxy adds no deliberate delay
    assert [r["rate_hz"] for r in doc["paced"]] == [250.0, 1000.0] and all(r["received"] > 0 for r in doc["paced"])
    assert "added by the proxy" in capsys.readouterr().out
