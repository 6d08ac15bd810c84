"""``hexdob-gcs bench --link-faults``: the command as users run it (short flights), its errors,
and a short version of the lockstep soak through a proxy process at 10 % loss.

The real figures come from the command itself (the README table: ``--link-faults
clean,loss10,loss30,loss30-jitter,blackout2``; the one-hour soak: ``--soak --soak-s 3600``);
these tests hold only what must be true at any length: the output is complete and
well-formed, every state is answered once and stepped once, nothing stalls for good.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hexdob_gcs.bench.linkfaults import SCHEMA, SOAK_SCHEMA, format_soak, soak
from sitl.launcher import REPO_ROOT

pytestmark = [pytest.mark.timeout(300)]


def _bench(*args: str, timeout_s: float = 280.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hexdob_gcs", "bench", *args], capture_output=True, text=True,
                          timeout=timeout_s, cwd=REPO_ROOT)


def test_bench_link_faults_table_json_and_markdown(tmp_path: Path) -> None:
    out_json, out_md = tmp_path / "lf.json", tmp_path / "lf.md"
    p = _bench("--link-faults", "clean,loss10", "--controller", "dob", "--duration", "4", "--link-clock",
               "lockstep", "--json", str(out_json), "--md", str(out_md))
    assert p.returncode == 0, p.stderr[-3000:]
    assert "profile" in p.stdout and "clean" in p.stdout and "loss10" in p.stdout
    doc = json.loads(out_json.read_text())
    assert doc["schema"] == SCHEMA and doc["config"]["clock"] == "lockstep"
    assert [(r["profile"], r["controller"]) for r in doc["runs"]] == [("clean", "dob"), ("loss10", "dob")]
    for r in doc["runs"]:
        assert r["ok"], r["error"]
        assert 0.0 < r["rms_xy_m"] <= r["max_xy_m"] < 1.0
        assert r["loop"]["invalid_targets"] == 0 and r["loop"]["watchdog_stop_events"] == 0
    clean, lossy = doc["runs"]
    # frames dropped by the faults (not the few sent before the app had spoken: no peer yet)
    assert clean["proxy"]["downlink_faults"] == 0 < lossy["proxy"]["downlink_faults"]
    assert lossy["loop"]["lockstep_resends"] > 0  # lost targets and states were sent again
    summary = {s["profile"]: s for s in doc["summary"]}
    assert summary["clean"]["x_clean"] == pytest.approx(1.0)
    # lockstep: the plant waits for the link, so 10 % loss costs wall time, not accuracy
    assert summary["loss10"]["x_clean"] <= 2.0
    md = out_md.read_text()
    assert md.count("| clean |") == 1 and "| loss10 |" in md and "```bash\nhexdob-gcs bench --link-faults" in md


@pytest.mark.parametrize(("args", "says"), [
    (["--link-faults", "no-such-profile"], "--link-faults"),
    (["--link-faults", "clean", "--controller", "nope"], "--controller"),
    (["--soak"], "--soak"),
    (["--link-faults", "clean,loss10", "--soak", "--soak-s", "10"], "one profile"),
])
def test_bench_link_faults_refuses_bad_options_with_a_clear_error(args: list[str], says: str) -> None:
    p = _bench(*args, timeout_s=60.0)
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert says in p.stderr and "Traceback" not in p.stderr, p.stderr[-2000:]


def test_short_lockstep_soak_through_a_lossy_proxy_process() -> None:
    doc = asyncio.run(soak(20.0, profile="loss10", seed=1, window_s=5.0, timeout_s=280.0))
    print(format_soak(doc))
    assert doc["schema"] == SOAK_SCHEMA and len(doc["windows"]) >= 3
    # no state answered twice, none older, none skipped: one lockstep period apart
    assert doc["repeated_states"] == 0 and doc["backward_states"] == 0 and doc["irregular_steps"] == 0
    assert doc["controller_runs"] == doc["answered_states"] >= 1990
    # the SITL stepped once per answered state (its stale re-sends refused), never more
    # (never more steps than answered states; a few of the free-running start's answered late)
    assert doc["sitl_steps"] is not None and -10 <= doc["sitl_steps"] - doc["answered_states_all"] <= 1
    assert doc["sitl_stale_targets"] > 0 and doc["loop"]["lockstep_resends"] > 0
    assert doc["sitl_idle_periods"] == 0 and doc["loop"]["watchdog_stop_events"] == 0
    assert doc["proxy"]["downlink"]["dropped_total"] > 0 and doc["proxy"]["uplink"]["dropped_total"] > 0
    for k in ("app", "sitl", "proxy"):
        assert doc["memory_end_mb"][k] - doc["memory_start_mb"][k] <= 10.0, (k, doc["memory_start_mb"], doc["memory_end_mb"])
