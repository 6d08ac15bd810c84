"""Fly a sweep's flights on dask.distributed and store each result as it lands.

:func:`run_flight` is the task (one :class:`~hexdob_gcs.sweep.spec.Flight` → one record);
it only calls :func:`hexdob_gcs.bench.engine.fly_inprocess`, a plain function, so a
worker needs nothing but this package. :func:`run_sweep` is the outermost layer, the
only one that knows about Dask:

- a local cluster of processes by default (one worker per core, one thread each), or an
  existing scheduler (``tcp://HOST:PORT``);
- every flight not yet in the store is submitted under its key; results are written as
  they complete, in whatever order, with a plain-text progress line on stderr (rate and
  time left);
- a worker that dies takes its running flights with it and the scheduler runs them again
  elsewhere: a flight's result depends only on its parameters and seed, so the re-run
  gives the same record.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

from hexdob_gcs.progress import Progress
from hexdob_gcs.sweep.spec import Flight
from hexdob_gcs.sweep.store import ResultStore

log = logging.getLogger(__name__)

TASK_PREFIX = "hexdob-flight-"


@functools.lru_cache(maxsize=4096)
def _stability(delay_s: float, tau_s: float, a0: float, a1: float, model_delay_s: float,
               nominal: Any, outer: Any) -> tuple[float, float]:
    from hexdob_gcs.control.stability import hinf_delay, hinf_delay_full_loop

    return (hinf_delay(delay_s, tau_s, a0, a1, n=1500),
            hinf_delay_full_loop(delay_s, tau_s, nominal, outer, a0, a1, n=1500,
                                 model_delay_s=model_delay_s))


def flight_tau_s(flight: Flight) -> float | None:
    """The Q-filter τ (s) the flight's controller applies (``None``: no DOB applied)."""
    from hexdob_gcs.config import THESIS_TAU_S

    if flight.controller == "dob-thesis":
        return THESIS_TAU_S
    if flight.controller == "dob":
        return float(flight.ctrl_cfg.effective_q_tau_s())
    return None


def stability_of(flight: Flight) -> dict[str, Any] | None:
    """Small-gain figures of the flight's DOB for the delay it really meets.

    The unmodelled delay is the plant's target-path delay minus the delay the observer
    models; ``hinf_dq`` is ‖Δ·Q‖∞ (the thesis's test), ``hinf_full_loop`` ‖Δ·T‖∞ with the
    position loop closed (``control/stability.py``). ``None`` for controllers without a DOB.
    """
    from hexdob_gcs.control.stability import outer_loop_tf
    from hexdob_gcs.named_controllers import nominal_from_config

    tau = flight_tau_s(flight)
    if tau is None:
        return None
    c = flight.ctrl_cfg
    td = max(0.0, float(flight.plant_cfg.attitude.attitude_delay_s) - float(c.model_delay_s))
    outer = outer_loop_tf(c.mpc_xy_p, c.mpc_xy_vel_p, c.mpc_xy_vel_i, c.mpc_xy_vel_d, c.vel_deriv_lpf_hz)
    nominal = nominal_from_config(flight.vehicle_cfg, c).tf
    dq, full = _stability(td, tau, float(c.q_a0), float(c.q_a1), float(c.model_delay_s), nominal, outer)
    return {"tau_s": tau, "unmodelled_delay_s": td, "hinf_dq": dq, "hinf_full_loop": full}


def run_flight(flight: Flight) -> dict[str, Any]:
    """Fly one flight in this process and return its record (the Dask task).

    A flight that cannot be flown (a config the controller refuses) gives a record with
    ``error`` set, not an exception: the sweep goes on.
    """
    from hexdob_gcs.bench.engine import EngineOptions, fly_inprocess, one_blas_thread
    from hexdob_gcs.bench.runs import ENGAGE_AT_S, RunSpec
    from hexdob_gcs.sweep.spec import code_fingerprint

    t0 = time.perf_counter()
    c0 = time.process_time()
    rec: dict[str, Any] = {"key": flight.key, "params": flight.params,
                           "tracking": bool(flight.scenario.tracking), "code": code_fingerprint()}
    try:
        # the margin's few small matrix products on one BLAS thread too: an awake OpenBLAS
        # pool spins on the other core after them, against the other worker's flight
        with one_blas_thread():
            rec["stability"] = stability_of(flight)
        with warnings.catch_warnings():
            # a sweep flies taus below the full-loop bound on purpose; the record says so
            warnings.simplefilter("ignore", RuntimeWarning)
            res = fly_inprocess(RunSpec(flight.scenario, flight.controller, flight.seed),
                                vehicle_cfg=flight.vehicle_cfg, ctrl_cfg=flight.ctrl_cfg,
                                plant_cfg=flight.plant_cfg, wind_data=flight.wind_data,
                                options=EngineOptions(shadow=flight.shadow, keep_trace=False))
        rec["metrics"] = res.metrics.as_dict()
        rec["crashed"] = bool((res.loop_stats or {}).get("disarmed_in_flight"))
        rec["error"] = None
        sim = res.sim_s + ENGAGE_AT_S  # the idle start before the engage is simulated too
    except Exception as exc:  # a record, not the end of the sweep
        rec["metrics"] = None
        rec["error"] = f"{type(exc).__name__}: {exc}"
        sim = 0.0
    rec["timing"] = {"sim_s": sim, "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                     "pid": os.getpid()}
    return rec


# ------------------------------------------------------------------------------ progress
def flight_work(f: Flight) -> float:
    """A flight's length for the time left (simulated s: take-off and record)."""
    return float(f.scenario.takeoff_s + f.scenario.duration_s)


class _Bar:
    """:class:`hexdob_gcs.progress.Progress` over the flights, weighed by their length, with
    the failures counted in its note."""

    def __init__(self, todo: Sequence[Flight], stream: TextIO | None) -> None:
        self.work = {f.key: flight_work(f) for f in todo}
        self.bar = Progress(len(todo), total_work=sum(self.work.values()), stream=stream)
        self.failed = 0

    def update(self, key: str, failed: bool) -> None:
        self.failed += int(failed)
        self.bar.advance(f"{self.failed} failed" if self.failed else "", work=self.work.get(key, 1.0),
                         label="flights")

    def close(self) -> None:
        self.bar.done()


# ------------------------------------------------------------------------------ Dask
@contextlib.contextmanager
def connect(workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: to ``scheduler`` when given, else on a local cluster of
    ``workers`` processes (default: one per core), one thread each; always closed."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise RuntimeError("the sweep needs dask.distributed: pip install 'dask[distributed]'") from exc
    if scheduler:
        client = Client(scheduler, timeout="20s")
        try:
            yield client
        finally:
            client.close()
        return
    import dask

    n = workers if workers is not None else (os.cpu_count() or 1)
    # loopback only, no dashboard; the scheduler's small HTTP server picks a free port.
    # The workers' statistical profiler (a thread sampling the flight's stack every 10 ms
    # for the dashboard nobody looks at here) and GIL monitor are off: a flight is one
    # long pure-Python task, and they cost it several per cent.
    with dask.config.set({"distributed.worker.profile.enabled": False,
                          "distributed.admin.system-monitor.gil.enabled": False}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


@dataclass
class SweepRun:
    """What a call of :func:`run_sweep` did."""

    total: int
    already: int
    flown: int = 0
    failed: int = 0
    lost: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 0
    foreign_code: str = ""

    @property
    def rate_per_s(self) -> float:
        return self.flown / self.wall_s if self.wall_s > 0 else math.nan


def run_sweep(flights: Sequence[Flight], store: ResultStore, *, workers: int | None = None,
              scheduler: str | None = None, progress: bool = True,
              on_record: Callable[[dict[str, Any]], None] | None = None,
              stream: TextIO | None = None) -> SweepRun:
    """Fly every flight not in ``store`` on Dask and append each record as it lands.

    ``on_record`` is called with each new record (tests use it to interrupt). Flights
    whose task failed for a reason outside the flight (every worker that tried it died)
    are listed in ``SweepRun.lost`` and not stored, so the next run flies them again.
    """
    seen: set[str] = set()
    todo: list[Flight] = []
    for f in flights:
        if f.key in store or f.key in seen:
            continue
        seen.add(f.key)
        todo.append(f)
    unique = len({f.key for f in flights})
    out = SweepRun(total=unique, already=unique - len(todo))
    if not todo:
        return out
    from distributed import as_completed

    from hexdob_gcs.sweep.spec import code_fingerprint

    code = code_fingerprint()
    t0 = time.monotonic()
    bar = _Bar(todo, stream) if progress else None
    with connect(workers, scheduler) as client:
        out.workers = len(client.scheduler_info().get("workers", {}))
        futures = client.map(run_flight, todo, key=[TASK_PREFIX + f.key for f in todo])
        try:
            for fut in as_completed(futures):
                # A future can come out "lost" for a moment when its worker dies (seen with the
                # CPU saturated): the scheduler runs it again elsewhere, so wait for it; only
                # an error (KilledWorker: every worker that tried it died) or a cancel loses it.
                try:
                    rec = fut.result()
                except (KeyboardInterrupt, SystemExit):
                    raise
                except BaseException as exc:  # dask's cancel is a CancelledError (BaseException)
                    out.lost.append(str(fut.key).removeprefix(TASK_PREFIX))
                    log.warning("flight %s lost: %r", fut.key, exc)
                    if bar:
                        bar.update(str(fut.key).removeprefix(TASK_PREFIX), failed=True)
                    continue
                fut.release()
                if rec.get("code") != code and not out.foreign_code:
                    # a worker with other code (or a source file edited since the sweep
                    # started): stored, its fingerprint in the record, and said
                    out.foreign_code = str(rec.get("code"))
                    log.warning("flight %s came from a worker running other code (%s, not %s)",
                                rec["key"], rec.get("code"), code)
                store.append(rec)
                out.flown += 1
                if rec.get("error"):
                    out.failed += 1
                if bar:
                    bar.update(str(rec.get("key")), failed=bool(rec.get("error")))
                if on_record is not None:
                    on_record(rec)
        finally:
            out.wall_s = time.monotonic() - t0
            if bar:
                bar.close()
            client.cancel(futures)
    return out
