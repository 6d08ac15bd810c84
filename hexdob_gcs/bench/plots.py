"""The thesis's figures redrawn from our runs (PNG; matplotlib is the optional ``plot`` extra).

- Fig. 6.2: thesis-sines, desired and flown x/y without and with the DOB (upper),
  attitude without and with it (lower);
- Fig. 6.3: thesis-sines, true against estimated disturbance, x and y;
- Fig. 7.2: tether-pull, one flight with the DOB off for the first half and on for the
  second: desired and flown x/y;
- Fig. 7.3: the same flight: d̂ x/y (left), raw u_r against DOB-corrected u (right).

matplotlib is imported only when a figure is drawn (:func:`hexdob_gcs.plots.pyplot`); without
it :class:`PlotUnavailable` says how to install it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hexdob_gcs.bench.metrics import Trace
from hexdob_gcs.plots import PlotUnavailable as PlotUnavailable
from hexdob_gcs.plots import pyplot


def _plt() -> Any:
    return pyplot()


def _rec(tr: Trace) -> Any:
    return tr.t_s >= 0.0


def fig_6_2(no_dob: Trace, dob: Trace, path: Path, title: str = "thesis-sines") -> Path:
    """Desired vs flown x, y (upper) and roll/pitch (lower), without (left) and with DOB."""
    plt = _plt()
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for col, (tr, name) in enumerate(((no_dob, "no DOB"), (dob, "with DOB"))):
        m = _rec(tr)
        t = tr.t_s[m]
        a = ax[0, col]
        a.plot(t, tr.setpoint_ned_m[m, 0], "k--", lw=1, label="x desired")
        a.plot(t, tr.position_ned_m[m, 0], "C0", lw=1.2, label="x")
        a.plot(t, tr.setpoint_ned_m[m, 1], "k:", lw=1, label="y desired")
        a.plot(t, tr.position_ned_m[m, 1], "C1", lw=1.2, label="y")
        a.set_title(f"position, {name}")
        a.set_ylabel("m (NED)")
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
        b = ax[1, col]
        b.plot(t, tr.roll_deg[m], "C2", lw=1, label="roll")
        b.plot(t, tr.pitch_deg[m], "C3", lw=1, label="pitch")
        b.set_title(f"attitude, {name}")
        b.set_ylabel("deg")
        b.set_xlabel("t (s)")
        b.grid(alpha=0.3)
        b.legend(fontsize=8, loc="upper right")
    ylim = (min(ax[0, 0].get_ylim()[0], ax[0, 1].get_ylim()[0]), max(ax[0, 0].get_ylim()[1], ax[0, 1].get_ylim()[1]))
    ax[0, 0].set_ylim(ylim)
    ax[0, 1].set_ylim(ylim)
    fig.suptitle(f"Fig. 6.2 redrawn: {title}, hexdob SITL over MAVLink")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_6_3(dob: Trace, path: Path, title: str = "thesis-sines") -> Path:
    """True against estimated disturbance, x and y."""
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    m = _rec(dob)
    t = dob.t_s[m]
    for i, axis in enumerate("xy"):
        a = ax[i]
        a.plot(t, dob.d_true_m_s2[m, i], "k", lw=1.2, label=f"true d_{axis}")
        a.plot(t, dob.d_hat_m_s2[m, i], "C3", lw=1, label=f"estimated d̂_{axis}")
        a.set_ylabel("m/s²")
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
    ax[1].set_xlabel("t (s) since DOB on")
    fig.suptitle(f"Fig. 6.3 redrawn: {title}, true vs estimated disturbance")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _dob_on_time(tr: Trace) -> float | None:
    m = _rec(tr) & tr.dob_on
    return float(tr.t_s[m][0]) if m.any() else None


def fig_7_2(toggle: Trace, path: Path, title: str = "tether-pull") -> Path:
    """Desired and flown x, y over one flight, DOB switched on half-way."""
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    m = _rec(toggle)
    t = toggle.t_s[m]
    t_on = _dob_on_time(toggle)
    for i, axis in enumerate("xy"):
        a = ax[i]
        a.plot(t, toggle.setpoint_ned_m[m, i], "k--", lw=1, label=f"{axis} desired")
        a.plot(t, toggle.position_ned_m[m, i], f"C{i}", lw=1.2, label=axis)
        if t_on is not None:
            a.axvline(t_on, color="gray", lw=1)
            a.text(t_on, a.get_ylim()[1], " DOB on", va="top", fontsize=8)
        a.set_ylabel("m (NED)")
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper left")
    ax[1].set_xlabel("t (s)")
    fig.suptitle(f"Fig. 7.2 redrawn: {title}, position without and with the DOB")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_7_3(toggle: Trace, path: Path, title: str = "tether-pull") -> Path:
    """Estimated disturbance (left) and raw vs DOB-corrected command (right)."""
    plt = _plt()
    fig, ax = plt.subplots(2, 2, figsize=(12, 6), sharex=True)
    m = _rec(toggle)
    t = toggle.t_s[m]
    t_on = _dob_on_time(toggle)
    for i, axis in enumerate("xy"):
        a = ax[i, 0]
        a.plot(t, toggle.d_hat_m_s2[m, i], "C3", lw=1, label=f"d̂_{axis}")
        a.plot(t, toggle.d_true_m_s2[m, i], "k", lw=0.8, alpha=0.5, label=f"true d_{axis}")
        a.set_ylabel("m/s²")
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper left")
        b = ax[i, 1]
        b.plot(t, toggle.u_r_m_s2[m, i], "C0", lw=1, label=f"u_r {axis} (raw)")
        b.plot(t, toggle.u_m_s2[m, i], "C3", lw=1, label=f"u {axis} (DOB)")
        b.grid(alpha=0.3)
        b.legend(fontsize=8, loc="upper left")
        for a_ in (a, b):
            if t_on is not None:
                a_.axvline(t_on, color="gray", lw=1)
    ax[0, 0].set_title("estimated disturbance")
    ax[0, 1].set_title("raw and DOB-applied acceleration command")
    ax[1, 0].set_xlabel("t (s)")
    ax[1, 1].set_xlabel("t (s)")
    fig.suptitle(f"Fig. 7.3 redrawn: {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_all(out_dir: Path, *, sines_no_dob: Trace | None, sines_dob: Trace | None,
             toggle: Trace | None) -> list[Path]:
    """Draw every figure whose traces are given; returns the written paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    if sines_no_dob is not None and sines_dob is not None:
        paths.append(fig_6_2(sines_no_dob, sines_dob, out_dir / "fig6_2_position_attitude.png"))
    if sines_dob is not None:
        paths.append(fig_6_3(sines_dob, out_dir / "fig6_3_disturbance.png"))
    if toggle is not None:
        paths.append(fig_7_2(toggle, out_dir / "fig7_2_position_toggle.png"))
        paths.append(fig_7_3(toggle, out_dir / "fig7_3_dhat_command.png"))
    return paths
