"""Per-run figures from a recorded flight (pure numpy; no I/O).

A :class:`Trace` holds one sample per control period, stamped with vehicle time
``t_s`` relative to the start of recording (see :mod:`.scenarios` for the timeline).
:func:`compute_metrics` turns it into a :class:`RunMetrics`:

- ``rms_xy_m`` / ``max_xy_m``: RMS and max horizontal distance to the setpoint, after
  ``warmup_s``;
- ``track_mean_3d_m``: mean 3-D distance to the setpoint after ``warmup_s`` (the
  Neural-Fly metric; reported for every run, the headline one for figure-8 paths);
- ``dhat_rms_err_m_s2``: RMS of the horizontal ‖d̂ − d_true‖ after ``warmup_s`` (SITL
  truth); ``None`` for a controller without a DOB;
- ``settle_s``: time for d̂ to come and stay within 10 % of a step (its error's RMS
  over a 0.5 s window, see :func:`settling_time`); the worst over the steps found, ``None`` when there is no step
  or no DOB, ``inf`` when d̂ never settled; ``settle_transient_s``: the same for the
  restarted observer against the running one (the transient alone, without the
  tracking lag of fast disturbances);
- ``tilt_max_deg`` (commanded), ``tilt_actual_max_deg`` (flown), ``thrust_max_norm``,
  ``thrust_min_norm``; ``saturated`` when the tilt or thrust limit clamped the command in
  any sample after ``warmup_s``, and the fraction of such samples.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]
B = NDArray[np.bool_]

SETTLE_BAND = 0.10
"""d̂ is settled when within this fraction of the step size."""
STEP_MIN_M_S2 = 0.5
"""Smallest change of the true disturbance (horizontal norm) counted as a step."""
STEP_WINDOW_S = 0.1
"""A step is a change of at least :data:`STEP_MIN_M_S2` within this window."""
SETTLE_SMOOTH_S = 0.5
"""The settling test uses the error's RMS over a centred window this long (s)."""
STEP_HOLD_S = 2.0
"""... whose new value then holds for this long."""


@dataclass
class Trace:
    """One flight, one row per control period (NED, SI units).

    ``t_s`` is record time (s, 0 = start of recording; negative rows are take-off and
    are ignored by the metrics). ``d_hat_m_s2`` and ``d_true_m_s2`` are the horizontal
    disturbance estimate and the SITL's true equivalent acceleration (x, y).
    ``dob_on`` says whether the DOB was enabled in that period.
    """

    t_s: F
    position_ned_m: F  # (N, 3)
    setpoint_ned_m: F  # (N, 3)
    d_hat_m_s2: F  # (N, 2)
    d_true_m_s2: F  # (N, 2)
    u_r_m_s2: F  # (N, 2)
    u_m_s2: F  # (N, 2)
    tilt_cmd_deg: F
    tilt_actual_deg: F
    roll_deg: F
    pitch_deg: F
    thrust_norm: F
    saturated: B
    dob_on: B
    d_hat0_m_s2: F | None = None  # (N, 2) shadow observer restarted at record time 0

    @classmethod
    def from_rows(cls, rows: dict[str, list[Any]]) -> Trace:
        """Build from lists of per-period values keyed like the fields."""
        def f(k: str, cols: int | None = None) -> F:
            a = np.asarray(rows[k], dtype=float)
            if cols is not None:
                a = a.reshape(-1, cols)
            return a

        return cls(
            t_s=f("t_s"),
            position_ned_m=f("position_ned_m", 3),
            setpoint_ned_m=f("setpoint_ned_m", 3),
            d_hat_m_s2=f("d_hat_m_s2", 2),
            d_true_m_s2=f("d_true_m_s2", 2),
            u_r_m_s2=f("u_r_m_s2", 2),
            u_m_s2=f("u_m_s2", 2),
            tilt_cmd_deg=f("tilt_cmd_deg"),
            tilt_actual_deg=f("tilt_actual_deg"),
            roll_deg=f("roll_deg"),
            pitch_deg=f("pitch_deg"),
            thrust_norm=f("thrust_norm"),
            saturated=np.asarray(rows["saturated"], dtype=bool),
            dob_on=np.asarray(rows["dob_on"], dtype=bool),
            d_hat0_m_s2=f("d_hat0_m_s2", 2) if "d_hat0_m_s2" in rows else None,
        )

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def save(self, path: str) -> None:
        """Write as a compressed ``.npz`` (one array per field)."""
        np.savez_compressed(path, **self.save_fields())

    @classmethod
    def load(cls, path: str) -> Trace:
        with np.load(path) as z:
            return cls(**{k: z[k] for k in z.files})

    def save_fields(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass(frozen=True)
class RunMetrics:
    """Figures of one run (see the module docstring)."""

    rms_xy_m: float
    max_xy_m: float
    track_mean_3d_m: float
    dhat_rms_err_m_s2: float | None
    d_true_rms_m_s2: float
    settle_s: float | None
    settle_transient_s: float | None
    n_steps: int
    tilt_max_deg: float
    tilt_actual_max_deg: float
    thrust_max_norm: float
    thrust_min_norm: float
    saturated: bool
    saturated_frac: float
    samples: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def find_steps(t_s: F, d_m_s2: F, *, min_step_m_s2: float = STEP_MIN_M_S2,
               window_s: float = STEP_WINDOW_S, hold_s: float = STEP_HOLD_S) -> list[tuple[float, float]]:
    """Steps of a disturbance: ``(t_start_s, size_m_s2)`` for each fast, lasting change.

    A sample is part of a step when the horizontal disturbance moved by at least
    ``min_step_m_s2`` over the preceding ``window_s``; consecutive such samples form one
    step, whose size is the distance between the value before it and the value once it
    stopped moving. The old value must have held, and the new value must then hold
    (within 10 % of the size), for ``hold_s``: a short pulse is not a step to settle to.
    """
    t = np.asarray(t_s, dtype=float)
    d = np.asarray(d_m_s2, dtype=float).reshape(len(t), -1)
    if len(t) < 2:
        return []
    lag = np.searchsorted(t, t - window_s, side="left")
    moved = np.linalg.norm(d - d[lag], axis=1) >= min_step_m_s2
    steps: list[tuple[float, float]] = []
    i = 0
    n = len(t)
    while i < n:
        if not moved[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and moved[j + 1]:
            j += 1
        before = d[lag[i]]
        after = d[min(n - 1, j)]
        size = float(np.linalg.norm(after - before))
        t_hold = t[min(n - 1, j)] + hold_s
        k = j + int(np.searchsorted(t[j:], t_hold, side="left"))
        held = k < n and bool(np.all(np.linalg.norm(d[j:k] - after, axis=1) <= SETTLE_BAND * size))
        k0 = int(np.searchsorted(t, t[lag[i]] - hold_s, side="left"))
        held = held and t[lag[i]] - t[0] >= hold_s and bool(
            np.all(np.linalg.norm(d[k0:lag[i] + 1] - before, axis=1) <= SETTLE_BAND * size))
        if size >= min_step_m_s2 and held:
            steps.append((float(t[lag[i]]), size))
        i = j + 1
    return steps


def settling_time(t_s: F, err_m_s2: F, t0_s: float, t_end_s: float, size_m_s2: float,
                  band: float = SETTLE_BAND, smooth_s: float = SETTLE_SMOOTH_S) -> float:
    """Time after ``t0_s`` from which the error stays within ``band × size`` until ``t_end_s``.

    The error is the RMS of ``‖err‖`` over a centred window of ``smooth_s`` (0: the raw
    norm), so sensor noise on d̂ does not count as "not settled". Returns 0 when it never
    left the band, ``inf`` when it is still outside at ``t_end_s`` (or there is no
    sample in the interval).
    """
    t = np.asarray(t_s, dtype=float)
    e = np.asarray(err_m_s2, dtype=float)
    if e.ndim > 1:
        e = np.linalg.norm(e, axis=1)
    m = (t >= t0_s) & (t < t_end_s)
    if not m.any():
        return math.inf
    tt, ee = t[m], e[m]
    if smooth_s > 0.0 and len(tt) > 1:
        c = np.concatenate([[0.0], np.cumsum(ee * ee)])
        lo = np.searchsorted(tt, tt - 0.5 * smooth_s, side="left")
        hi = np.searchsorted(tt, tt + 0.5 * smooth_s, side="right")
        ee = np.sqrt((c[hi] - c[lo]) / np.maximum(hi - lo, 1))
    out = ee > band * size_m_s2
    if not out.any():
        return 0.0
    last = int(np.nonzero(out)[0][-1])
    if last == len(tt) - 1:
        return math.inf
    return float(tt[last + 1] - t0_s)


def _rms(x: F) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


def compute_metrics(tr: Trace, warmup_s: float, has_dob: bool) -> RunMetrics:
    """Figures of one recorded flight (see the module docstring).

    Settling (worst of): the shadow observer ``d_hat0_m_s2`` restarted from 0 at record
    time 0 (a step from 0 to the disturbance, as in thesis Fig. 6.3; size = the largest
    true disturbance of the record, so "within 10 %" is of the disturbance it has to
    learn); the DOB switched on during the record (the Fig. 7.2 flight), same size; and
    every held step :func:`find_steps` finds in the true disturbance. Sizes below
    :data:`STEP_MIN_M_S2` are skipped (calm air has nothing to settle to).
    """
    rec = tr.t_s >= 0.0
    win = tr.t_s >= warmup_s
    if not win.any():
        raise ValueError(f"no samples after the warm-up ({warmup_s} s): flight too short")
    err = tr.position_ned_m - tr.setpoint_ned_m
    exy = np.linalg.norm(err[win, :2], axis=1)
    e3 = np.linalg.norm(err[win], axis=1)
    dtrue_norm = np.linalg.norm(tr.d_true_m_s2[rec], axis=1)
    dhat_err = tr.d_hat_m_s2 - tr.d_true_m_s2

    dhat_rms: float | None = None
    settle: float | None = None
    settle_tr: float | None = None
    n_steps = 0
    if has_dob and tr.dob_on[win].any():
        sel = win & tr.dob_on
        dhat_rms = _rms(np.linalg.norm(dhat_err[sel], axis=1))
        size0 = float(np.max(dtrue_norm)) if dtrue_norm.size else 0.0
        t_last = float(tr.t_s[-1]) + 1e-9
        times: list[float] = []
        # 1. the shadow observer restarted from 0 at record time 0
        if tr.d_hat0_m_s2 is not None and size0 >= STEP_MIN_M_S2:
            ok = rec & np.all(np.isfinite(tr.d_hat0_m_s2), axis=1)
            if ok.any():
                err0 = tr.d_hat0_m_s2[ok] - tr.d_true_m_s2[ok]
                times.append(settling_time(tr.t_s[ok], err0, float(tr.t_s[ok][0]), t_last, size0))
                # the restart's transient alone: against the running observer (same
                # inputs), so the tracking lag of fast disturbances does not count
                err_tr = tr.d_hat0_m_s2[ok] - tr.d_hat_m_s2[ok]
                settle_tr = settling_time(tr.t_s[ok], err_tr, float(tr.t_s[ok][0]), t_last, size0)
        # 2. the DOB switched on during the record (Fig. 7.2 flight), and held steps
        on = rec & tr.dob_on
        events: list[tuple[float, float]] = []
        if on.any() and not tr.dob_on[rec][0] and size0 >= STEP_MIN_M_S2:
            events.append((float(tr.t_s[on][0]), size0))
        t_first_on = float(tr.t_s[on][0]) if on.any() else math.inf
        events += [(ts, size) for ts, size in find_steps(tr.t_s[on], tr.d_true_m_s2[on])
                   if ts > t_first_on + STEP_WINDOW_S]
        events.sort()
        for k, (ts, size) in enumerate(events):
            t_next = events[k + 1][0] if k + 1 < len(events) else t_last
            times.append(settling_time(tr.t_s, dhat_err, ts, t_next, size))
        n_steps = len(times)
        if times:
            settle = max(times)

    sat = tr.saturated[win]
    return RunMetrics(
        rms_xy_m=_rms(exy),
        max_xy_m=float(np.max(exy)),
        track_mean_3d_m=float(np.mean(e3)),
        dhat_rms_err_m_s2=dhat_rms,
        d_true_rms_m_s2=_rms(np.linalg.norm(tr.d_true_m_s2[win], axis=1)),
        settle_s=settle,
        settle_transient_s=settle_tr,
        n_steps=n_steps,
        tilt_max_deg=float(np.max(tr.tilt_cmd_deg[win])),
        tilt_actual_max_deg=float(np.max(tr.tilt_actual_deg[win])),
        thrust_max_norm=float(np.max(tr.thrust_norm[win])),
        thrust_min_norm=float(np.min(tr.thrust_norm[win])),
        saturated=bool(sat.any()),
        saturated_frac=float(np.mean(sat)),
        samples=int(win.sum()),
    )
