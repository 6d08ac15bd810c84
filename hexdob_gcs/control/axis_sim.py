"""Per-axis closed-loop simulation of the real :class:`Controller` on a linear plant.

No MAVLink, no 6-DOF: the north axis only, physically correct in the way that matters
(CONTROL.md care 3): the disturbance is a force on the body and enters at the *output*,

    a(t) = Λp(s)·u_sent(t) + d(t),   Λp = Λn·e^(−s·Td),   ẍ = a,

with ``u_sent`` the horizontal acceleration command the controller actually sent (after
its limits), held over each control period. The plant is discretised exactly (ZOH) at
the control period; Td is rounded to whole periods. The controller sees the position,
velocity and the measured acceleration ``a`` (+ optional white noise).

Run ``python -m hexdob_gcs.control.axis_sim`` for the RMS table of CONTROL.md's check.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from hexdob_gcs.control.controller import Controller, ControlLimits, DobSpec
from hexdob_gcs.control.lti import TransferFunction
from hexdob_gcs.control.nominal import NominalModel, pid_attitude_loop
from hexdob_gcs.control.position import CascadeGains
from hexdob_gcs.control.qfilter import QFilterSpec
from hexdob_gcs.control.stability import tau_recommended_delay
from hexdob_gcs.frames import GRAVITY_M_S2, quat_from_euler
from hexdob_gcs.types import Setpoint, VehicleState

FloatArray = NDArray[np.float64]

#: The thesis ch. 6 profile: offset −1.25 m/s² plus three sinusoids whose amplitudes add
#: to 3.75 m/s². Amplitudes and frequencies are those of the x axis of the SITL's
#: ``configs/wind/thesis-sines.toml``; the phases are all π/2 (cosines) so the profile
#: really spans the thesis's range: 0.05, 0.13 and 0.31 Hz are odd multiples of 0.01 Hz,
#: so at t = 0 all peak (2.5 m/s²) and at t = 50 s all trough (−5 m/s²); period 100 s.
THESIS_SINES_OFFSET_M_S2 = -1.25
THESIS_SINES_TERMS: tuple[tuple[float, float, float], ...] = (
    # (amplitude m/s², frequency Hz, phase rad)
    (2.0, 0.05, math.pi / 2),
    (1.25, 0.13, math.pi / 2),
    (0.5, 0.31, math.pi / 2),
)


def thesis_sines(t_s: float) -> float:
    """Sum-of-sines disturbance (equivalent acceleration, m/s²) at time ``t_s``."""
    v = THESIS_SINES_OFFSET_M_S2
    for amp, f_hz, ph in THESIS_SINES_TERMS:
        v += amp * math.sin(2.0 * math.pi * f_hz * t_s + ph)
    return v


@dataclass(frozen=True)
class AxisSimResult:
    """Time series (one sample per control period) and summary of a run."""

    t_s: FloatArray
    x_m: FloatArray
    d_true_m_s2: FloatArray
    d_hat_m_s2: FloatArray
    u_r_m_s2: FloatArray
    u_sent_m_s2: FloatArray
    tilt_saturated: NDArray[np.bool_]
    skip_s: float

    def _mask(self) -> NDArray[np.bool_]:
        return np.asarray(self.t_s >= self.skip_s)

    @property
    def rms_m(self) -> float:
        """RMS position error after ``skip_s`` (m)."""
        return float(np.sqrt(np.mean(self.x_m[self._mask()] ** 2)))

    @property
    def max_abs_m(self) -> float:
        """Largest |position error| after ``skip_s`` (m)."""
        return float(np.max(np.abs(self.x_m[self._mask()])))

    @property
    def d_err_rms_m_s2(self) -> float:
        """RMS of d̂ − d after ``skip_s`` (m/s²)."""
        m = self._mask()
        return float(np.sqrt(np.mean((self.d_hat_m_s2[m] - self.d_true_m_s2[m]) ** 2)))


class AxisPlant:
    """``Λn·e^(−s·Td)`` then a double integrator, disturbance added at the acceleration."""

    def __init__(self, inner: TransferFunction, delay_s: float, dt_s: float) -> None:
        a, b, c, d = signal.tf2ss(inner.num, inner.den)
        n = a.shape[0]
        # States [inner (n), v, x]; inputs [u_delayed, d]; v' = C x_inner + d, x' = v.
        big_a = np.zeros((n + 2, n + 2))
        big_a[:n, :n] = a
        big_a[n, :n] = c[0]
        big_a[n + 1, n] = 1.0
        big_b = np.zeros((n + 2, 2))
        big_b[:n, 0] = b[:, 0]
        big_b[n, 0] = float(d[0, 0])
        big_b[n, 1] = 1.0
        ad, bd, _, _, _ = signal.cont2discrete((big_a, big_b, np.eye(n + 2), np.zeros((n + 2, 2))),
                                               dt_s, method="zoh")
        self._ad, self._bd = ad, bd
        self._c_inner = np.asarray(c[0], dtype=float)
        self._d_inner = float(d[0, 0])
        self.n = n
        self.delay_steps = int(round(delay_s / dt_s))
        self._line = [0.0] * self.delay_steps
        self.x = np.zeros(n + 2)

    @property
    def position_m(self) -> float:
        return float(self.x[self.n + 1])

    @property
    def velocity_m_s(self) -> float:
        return float(self.x[self.n])

    def accel(self, d: float) -> float:
        """Acceleration now: inner-loop output plus the disturbance (m/s²)."""
        return float(self._c_inner @ self.x[: self.n]) + self._d_inner * self._line[0] + d

    def inner_accel(self) -> float:
        return float(self._c_inner @ self.x[: self.n]) + self._d_inner * self._line[0]

    def step(self, u: float, d: float) -> None:
        """Advance one period with command ``u`` entering the delay line."""
        self._line.append(u)
        u_del = self._line.pop(0)
        self.x = self._ad @ self.x + self._bd @ np.array([u_del, d])


def simulate_axis(controller: Controller, disturbance: Callable[[float], float],
                  duration_s: float = 60.0, delay_s: float = 0.1,
                  plant_inner: TransferFunction | None = None,
                  accel_noise_std_m_s2: float = 0.0, seed: int = 0, skip_s: float = 5.0,
                  hold_z_m: float = -10.0,
                  on_step: Callable[[float, Controller], None] | None = None) -> AxisSimResult:
    """Hold north = 0 under ``disturbance(t)`` (m/s², along north) with ``controller``.

    ``plant_inner`` defaults to the controller's own nominal Λn (the thesis setting:
    the only model error is the extra delay ``delay_s``). ``on_step(t_s, controller)``
    runs before each period (e.g. to switch the DOB at a given time).
    """
    dt = controller.dt_s
    inner = plant_inner if plant_inner is not None else controller.nominal.tf
    plant = AxisPlant(inner, delay_s, dt)
    rng = np.random.default_rng(seed)
    n = int(round(duration_s / dt))
    out = {k: np.zeros(n) for k in ("t", "x", "d", "dh", "ur", "u")}
    sat = np.zeros(n, dtype=bool)
    sp = Setpoint((0.0, 0.0, hold_z_m))
    for k in range(n):
        t = k * dt
        if on_step is not None:
            on_step(t, controller)
        d = disturbance(t)
        a_in = plant.inner_accel()
        a = a_in + d
        pitch = -math.atan2(a_in, GRAVITY_M_S2)
        q = quat_from_euler(0.0, pitch, 0.0)
        a_meas = a + (rng.normal(0.0, accel_noise_std_m_s2) if accel_noise_std_m_s2 > 0 else 0.0)
        state = VehicleState(t, (plant.position_m, 0.0, hold_z_m), (plant.velocity_m_s, 0.0, 0.0),
                             (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                             (0.0, 0.0, 0.0), (a_meas, 0.0, 0.0))
        _, diag = controller.update(dt, state, sp)
        out["t"][k] = t
        out["x"][k] = plant.position_m
        out["d"][k] = d
        out["dh"][k] = diag.d_hat_m_s2[0]
        out["ur"][k] = diag.u_r_m_s2[0]
        out["u"][k] = diag.u_m_s2[0]
        sat[k] = diag.tilt_saturated
        plant.step(diag.u_m_s2[0], d)
    return AxisSimResult(out["t"], out["x"], out["d"], out["dh"], out["ur"], out["u"], sat, skip_s)


def cascade_hold_error(gains: CascadeGains, limits: ControlLimits, dt_s: float, nominal: NominalModel,
                       delay_s: float, d_m_s2: FloatArray, *, settled_m_s2: float = 0.0) -> FloatArray:
    """The error (m) the cascade alone (no DOB) would have held against a recorded disturbance.

    Parameters
    ----------
    gains, limits : CascadeGains, ControlLimits
        The position loop and its limits, as flown.
    dt_s : float
        Control period (s); ``d_m_s2`` is sampled at it.
    nominal : NominalModel
        The inner loop Λn the simulated plant responds with (the fitted model).
    delay_s : float
        The inner loop's pure delay (s).
    d_m_s2 : ndarray
        The disturbance along one axis (equivalent acceleration, m/s²), one value per period.
    settled_m_s2 : float
        The disturbance the cascade had settled on before (its velocity integrator holds it
        with no position error). The response is that to ``d_m_s2 − settled_m_s2`` from
        rest: exact while the loop is linear (the tilt limit not reached).

    Returns
    -------
    ndarray
        Position error (m), one value per sample of ``d_m_s2``.
    """
    d = np.asarray(d_m_s2, dtype=float)
    if d.ndim != 1 or d.size == 0 or not np.all(np.isfinite(d)) or not math.isfinite(settled_m_s2):
        raise ValueError("d_m_s2 must be a non-empty 1-D array of finite values, settled_m_s2 finite")
    change = d - settled_m_s2
    ctl = Controller("pid", gains, DobSpec(nominal, QFilterSpec(1.0), analysis_delay_s=delay_s),
                     limits, dt_s, has_dob=False)

    def disturbance(t: float) -> float:
        return float(change[min(int(round(t / dt_s)), change.size - 1)])

    r = simulate_axis(ctl, disturbance, duration_s=change.size * dt_s, delay_s=delay_s,
                      plant_inner=nominal.tf, skip_s=0.0)
    return np.asarray(r.x_m[:d.size], dtype=float)


def lowpass(x: FloatArray, dt_s: float, omega: float, x0: float | None = None) -> FloatArray:
    """``x`` through a 2nd-order Butterworth low-pass at ``omega`` (rad/s), discretised by
    the bilinear transform at ``dt_s``, started at rest on ``x0`` (default ``x[0]``: no
    start-up transient for a series that begins steady). Causal: the output lags by about ``1.4/omega`` s.
    Series too short to filter, or an ``omega`` at or above Nyquist, are returned as they are."""
    x = np.asarray(x, dtype=float)
    f_hz = omega / (2.0 * math.pi)
    if x.size < 2 or not (0.0 < f_hz < 0.5 / dt_s):
        return x.copy()
    b, a = signal.butter(2, f_hz, fs=1.0 / dt_s)
    y, _ = signal.lfilter(b, a, x, zi=signal.lfilter_zi(b, a) * (x[0] if x0 is None else x0))
    return np.asarray(y, dtype=float)


#: The thesis hexarotor's hover thrust: 3.99 kg on six 1.8 kgf motors (Table 7.1).
THESIS_HOVER_THRUST_NORM = 3.99 / (6 * 1.8)


def thesis_controller(name: str, q_tau_s: float, dt_s: float = 0.01,
                      delay_s: float = 0.1) -> Controller:
    """A controller on the thesis vehicle from plain values (no config files).

    Λn = eq. 2.18 with the thesis gains, PX4's default cascade, 35° tilt; ``name`` is
    ``"pid"`` (observer as monitor), ``"dob"`` or ``"oracle"``.
    """
    dob = DobSpec(pid_attitude_loop(0.0282, 8.46, 28.2, 0.846), QFilterSpec(q_tau_s),
                  analysis_delay_s=delay_s)
    return Controller(name, CascadeGains(), dob, ControlLimits(THESIS_HOVER_THRUST_NORM), dt_s,
                      has_dob=name.startswith("dob"), oracle=(name == "oracle"))


def main() -> int:
    """Print the RMS figures of CONTROL.md's linear per-axis check."""
    dt = 0.01
    tau_rec = max(tau_recommended_delay(0.1), 2.0 * dt)
    rows: list[tuple[str, float, AxisSimResult]] = []
    for label, name, tau in (("pid (no DOB)", "pid", tau_rec),
                             ("dob tau=0.25 s", "dob", 0.25),
                             (f"dob tau={tau_rec:.3f} s (recommended)", "dob", tau_rec),
                             ("dob tau=0.06 s", "dob", 0.06),
                             ("oracle", "oracle", tau_rec)):
        c = thesis_controller(name, tau, dt)
        if name == "oracle":
            class _Ff:
                def __init__(self, ctl: Controller) -> None:
                    self.ctl = ctl

                def __call__(self, t: float) -> float:
                    d = thesis_sines(t)
                    self.ctl.set_disturbance_feedforward((d, 0.0))
                    return d
            r = simulate_axis(c, _Ff(c))
        else:
            r = simulate_axis(c, thesis_sines)
        rows.append((label, tau, r))
    print("per-axis check: Λn = eq. 2.18 (thesis gains), Td = 0.1 s, 100 Hz, thesis sum-of-sines, 60 s, RMS after 5 s")
    base = rows[0][2].rms_m
    for label, _, r in rows:
        print(f"  {label:34s} RMS {r.rms_m:6.3f} m  max {r.max_abs_m:6.3f} m  "
              f"d-err RMS {r.d_err_rms_m_s2:6.3f} m/s²  gain x{base / r.rms_m:5.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
