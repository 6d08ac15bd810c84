"""Synthetic flight data for the identification tests: a known inner loop inside a
position loop, with doublets added to the command and noise on the measured attitude.

Pure numpy/scipy; the truth is simulated at 1 kHz (the command held between 100 Hz
control periods, the delay exact to the millisecond) and then sampled like telemetry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

G = 9.80665


@dataclass(frozen=True)
class Flight:
    t_cmd_s: np.ndarray
    cmd_rad: np.ndarray
    t_att_s: np.ndarray
    att_rad: np.ndarray
    true_att_rad: np.ndarray


def doublet_train(t_s: np.ndarray, *, start_s: float = 2.0, every_s: float = 5.0, count: int = 5,
                  half_s: float = 0.3, amp_rad: float = math.radians(4.0), kind: str = "doublet") -> np.ndarray:
    """Repeated doublets (+a for half_s, −a for half_s) or 3-2-1-1s, every ``every_s``."""
    x = np.zeros_like(t_s)
    for i in range(count):
        t0 = start_s + i * every_s
        if kind == "doublet":
            x[(t_s >= t0) & (t_s < t0 + half_s)] = amp_rad
            x[(t_s >= t0 + half_s) & (t_s < t0 + 2 * half_s)] = -amp_rad
        else:  # 3-2-1-1
            edges = np.cumsum([0, 3, 2, 1, 1]) * half_s + t0
            for j, s in enumerate((1, -1, 1, -1)):
                x[(t_s >= edges[j]) & (t_s < edges[j + 1])] = s * amp_rad
    return x


def fly(num: np.ndarray, den: np.ndarray, delay_s: float, *, duration_s: float = 30.0,
        gain: float = 1.0, noise_rad: float = math.radians(0.2), rng: np.random.Generator,
        control_hz: float = 100.0, telemetry_hz: float = 100.0, feedback: bool = True,
        wind_m_s2: float = 0.3, exc_kind: str = "doublet", exc_count: int = 6,
        exc_every_s: float = 4.5, exc_half_s: float = 0.3, exc_amp_rad: float = math.radians(4.0),
        jitter_s: float = 0.0) -> Flight:
    """One axis of a hover: x'' = g·θ + wind, PD position loop + excitation → θ_cmd."""
    fs = 1000.0
    dt = 1.0 / fs
    n = int(round(duration_s * fs))
    t = np.arange(n) * dt
    a, b, c, d = signal.tf2ss(np.asarray(num, float) * gain, den)
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), dt, method="zoh")
    x = np.zeros(ad.shape[0])
    steps = int(round(fs / control_hz))
    dn = int(round(delay_s * fs))
    exc = doublet_train(t, start_s=2.0, every_s=exc_every_s, count=exc_count, half_s=exc_half_s,
                        amp_rad=exc_amp_rad, kind=exc_kind)
    # a slowly varying wind acceleration (filtered noise)
    wraw = rng.standard_normal(n)
    bw, aw = signal.butter(1, 0.3 / (fs / 2))
    wind = wind_m_s2 * signal.lfilter(bw, aw, wraw) / max(np.std(signal.lfilter(bw, aw, wraw)), 1e-9)
    cmd = np.zeros(n)
    theta = np.zeros(n)
    pos = vel = 0.0
    u_hold = 0.0
    kp, kd = 0.6, 1.2  # rad per m, rad per m/s (gentle: bandwidth well below the inner loop)
    for k in range(n):
        if k % steps == 0:
            pos_cmd = -(kp * pos + kd * vel) / G if feedback else 0.0
            u_hold = float(np.clip(pos_cmd, -0.3, 0.3) + exc[k])
        cmd[k] = u_hold
        uin = cmd[k - dn] if k >= dn else 0.0
        y = float(cd[0] @ x + dd[0, 0] * uin)
        theta[k] = y
        x = ad @ x + bd[:, 0] * uin
        acc = G * math.tan(y) + wind[k]
        vel += acc * dt
        pos += vel * dt
    ctl = np.arange(0, n, steps)
    tel_idx = np.arange(0, n, int(round(fs / telemetry_hz)))
    t_att = t[tel_idx] + (rng.uniform(0, jitter_s, tel_idx.size) if jitter_s > 0 else 0.0)
    att = theta[tel_idx] + noise_rad * rng.standard_normal(tel_idx.size)
    return Flight(t[ctl], cmd[ctl], np.sort(t_att), att, theta[tel_idx])


def lag(T_s: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([1.0]), np.array([T_s, 1.0])


def second_order(omega: float, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([omega * omega]), np.array([1.0, 2 * zeta * omega, omega * omega])


def pid_loop(J: float, P: float, I: float, D: float) -> tuple[np.ndarray, np.ndarray]:  # noqa: E741
    return np.array([D, P, I]), np.array([J, D, P, I])
