"""Robust choice of the Q-filter τ from an identified inner loop and its uncertainty.

The DOB models the vehicle as ``Λn(s)·e^(−s·Td_model)`` (``Td_model = 0``: the thesis's
form; ``Td_model`` = the fitted delay: the delayed form, ``d̂ = Q·Λn⁻¹·a − Q·e^(−s·Td_model)·u``).
A vehicle whose real loop is ``P(s) = K·Λ(s)·e^(−s·Td)`` then has the multiplicative
uncertainty

    ``Δ(jω) = P(jω) / (Λn(jω)·e^(−jω·Td_model)) − 1``

and the DOB loop is robustly stable when ``‖Δ·Q‖∞ < 1`` (thesis eq. 5.6). With the
fit's confidence region given by bootstrap draws ``P_b``, only ``|Δ|`` matters for the
small gain, so the worst case over the region at each frequency is the envelope
``max_b |Δ_b(jω)|``, and the τ that keeps ``‖Δ·Q‖∞ ≤ margin`` for *every* draw is the
smallest τ with ``sup_ω envelope(ω)·|Q(jω)| ≤ margin``
(:func:`hexdob_gcs.control.stability.tau_min_freq_data` on the envelope).

A measured frequency response ``H(jω)`` on its coherent band gives frequency-data Δ the
same way (``P = H``).

:func:`delay_analysis` and :func:`freq_data_analysis` are ``hexdob-gcs analyze``'s tables:
``‖Δ·Q‖∞`` for the pure delay ``Δ = e^(−s·Td) − 1`` over τ and Td (and with the outer
position loop closed), and for a measured Δ.

Pure: numpy and the control core only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hexdob_gcs.control.identify import FrequencyResponse, Model
from hexdob_gcs.control.lti import TransferFunction
from hexdob_gcs.control.qfilter import q_bandwidth_rad_s, q_mag
from hexdob_gcs.control.stability import (
    DEFAULT_MARGIN,
    hinf_delay,
    hinf_delay_full_loop,
    hinf_freq_data,
    tau_min_delay,
    tau_min_freq_data,
    tau_min_full_loop,
    tau_recommended_delay,
)

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: The two forms of the DOB the analysis is done for.
DOB_FORMS = ("thesis", "delayed")


def analysis_grid(dt_s: float | None = None, n: int = 3000) -> FloatArray:
    """Log grid 0.01 rad/s … 1000 rad/s (or 3× the Nyquist frequency of ``dt_s``)."""
    hi = 1e3 if dt_s is None else max(1e3, 3.0 * math.pi / dt_s)
    return np.logspace(-2.0, math.log10(hi), n)


def nominal_of(model: Model) -> Model:
    """The DOB's nominal for a fitted model: the same shape, unit gain, no delay."""
    return Model(model.kind, dict(model.params), 0.0, 1.0, model.pid)


def model_delta(w_rad_s: ArrayLike, plant: Model, nominal: Model, model_delay_s: float
                ) -> ComplexArray:
    """``Δ(jω) = K Λ(jω) e^(−jωTd) / (Λn(jω) e^(−jω·Td_model)) − 1`` for one plant."""
    w = np.asarray(w_rad_s, dtype=float)
    p = plant.freqresp(w, with_delay=True)
    n = nominal.freqresp(w, with_delay=False) / nominal.gain * np.exp(-1j * w * model_delay_s)
    return np.asarray(p / n - 1.0, dtype=np.complex128)


def delta_envelope(w_rad_s: ArrayLike, plants: Iterable[Model], nominal: Model,
                   model_delay_s: float) -> FloatArray:
    """``max_b |Δ_b(jω)|`` over the plants (the worst case of the confidence region)."""
    w = np.asarray(w_rad_s, dtype=float)
    env = np.zeros(w.size)
    any_ = False
    for p in plants:
        env = np.maximum(env, np.abs(model_delta(w, p, nominal, model_delay_s)))
        any_ = True
    if not any_:
        raise ValueError("delta_envelope needs at least one plant")
    return env


def region_envelope(w_rad_s: ArrayLike, point: Model, draws: Sequence[Model], nominal: Model,
                    model_delay_s: float) -> FloatArray:
    """``max |Δ(jω)|`` over the point estimate and its bootstrap draws (the confidence region)."""
    env_p = np.abs(model_delta(w_rad_s, point, nominal, model_delay_s))
    return np.maximum(env_p, delta_envelope(w_rad_s, draws, nominal, model_delay_s)) if draws else env_p


@dataclass(frozen=True)
class MeasuredFrf:
    """A measured frequency response as plain arrays.

    ``omega_rad_s`` (rad/s) and ``h`` (complex), the coherent band ``band_rad_s`` (rad/s;
    ``(nan, nan)`` when nothing was coherent) and the coherence γ² (``None`` when not
    known). :meth:`of` takes a :class:`~hexdob_gcs.control.identify.FrequencyResponse`.
    """

    omega_rad_s: FloatArray
    h: ComplexArray
    band_rad_s: tuple[float, float]
    coherence: FloatArray | None = None

    @classmethod
    def of(cls, frf: FrequencyResponse) -> MeasuredFrf:
        return cls(frf.omega_rad_s, frf.h, frf.band_rad_s, frf.coherence)

    def band_mask(self) -> NDArray[np.bool_]:
        """The finite points on the coherent band (all False without a band)."""
        lo, hi = self.band_rad_s
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return np.zeros(self.omega_rad_s.size, dtype=bool)
        w = self.omega_rad_s
        return np.asarray((w >= lo) & (w <= hi) & np.isfinite(self.h), dtype=bool)


def _frf_delta_all(frf: MeasuredFrf, nominal: Model, model_delay_s: float) -> ComplexArray:
    """``Δ(jω) = H(jω)/(Λn(jω)e^(−jω·Td_model)) − 1`` at every point of the FRF."""
    w = frf.omega_rad_s
    n = nominal.freqresp(w, with_delay=False) / nominal.gain * np.exp(-1j * w * model_delay_s)
    return np.asarray(frf.h / n - 1.0, dtype=np.complex128)


def frf_delta(frf: FrequencyResponse | MeasuredFrf, nominal: Model, model_delay_s: float,
              coherent_only: bool = True) -> tuple[FloatArray, ComplexArray]:
    """Measured ``Δ(jω) = H(jω)/(Λn(jω)e^(−jω·Td_model)) − 1`` on the coherent band.

    The band is the widest contiguous stretch with ``γ² ≥`` the threshold
    (:attr:`FrequencyResponse.band_rad_s`): isolated coherent points outside it are
    chance with few averages and are not used. Returns ``(ω, Δ)`` there (rad/s).
    """
    m = frf if isinstance(frf, MeasuredFrf) else MeasuredFrf.of(frf)
    sel = m.band_mask() if coherent_only else np.isfinite(m.h)
    return m.omega_rad_s[sel], _frf_delta_all(m, nominal, model_delay_s)[sel]


@dataclass(frozen=True)
class RobustTau:
    """τ for one DOB form and one set of Δ data.

    ``tau_min_s``: smallest τ with the worst-case ``‖Δ·Q‖∞ < 1``; ``tau_recommended_s``:
    smallest with ``≤ margin`` (rounded up to 1 ms, at least ``min_tau_s``);
    ``hinf_at_recommended``: the worst-case norm there; ``peak_rad_s``: where it peaks.
    """

    form: str
    model_delay_s: float
    margin: float
    tau_min_s: float
    tau_recommended_s: float
    hinf_at_recommended: float
    peak_rad_s: float
    source: str

    def as_dict(self) -> dict[str, float | str]:
        return {"form": self.form, "model_delay_s": self.model_delay_s, "margin": self.margin,
                "tau_min_s": self.tau_min_s, "tau_recommended_s": self.tau_recommended_s,
                "hinf_at_recommended": self.hinf_at_recommended, "peak_rad_s": self.peak_rad_s,
                "source": self.source}


def tau_for_delta(w_rad_s: ArrayLike, delta_mag: ArrayLike, *, form: str, model_delay_s: float,
                  margin: float = DEFAULT_MARGIN, a0: float = 1.0, a1: float = 2.0,
                  min_tau_s: float = 0.0, round_to_s: float = 1e-3, source: str = "model"
                  ) -> RobustTau:
    """Smallest τ with ``max |Δ·Q| ≤ margin`` (and ``< 1``) for the given ``|Δ|`` data."""
    if not (0.0 < margin < 1.0):
        raise ValueError(f"margin must be in (0, 1), got {margin!r}")
    w = np.asarray(w_rad_s, dtype=float)
    d = np.abs(np.asarray(delta_mag))
    t_min = tau_min_freq_data(w, d, a0, a1, level=1.0)
    t_rec = tau_min_freq_data(w, d, a0, a1, level=margin)
    t_rec = max(math.ceil(t_rec / round_to_s - 1e-9) * round_to_s, min_tau_s)
    vals = d * q_mag(w, t_rec, a0, a1)
    k = int(np.argmax(vals))
    return RobustTau(form, model_delay_s, margin, t_min, t_rec,
                     hinf_freq_data(w, d, t_rec, a0, a1), float(w[k]), source)


#: Coherence above which the measured FRF bounds τ (the band's looser 0.6 is reported only):
#: with a handful of Welch averages a γ² of 0.6-0.9 still leaves errors of tens of percent
#: in |H|, which would set τ by estimation noise rather than by the vehicle.
FRF_BOUND_COHERENCE = 0.9


def _frf_taus(frf: MeasuredFrf, nom: Model, md: float, trusted_coherence: float, **kw: Any
              ) -> dict[str, RobustTau]:
    """``frf`` (the coherent band) and ``frf_trusted`` (γ² ≥ ``trusted_coherence``) τ."""
    sel = frf.band_mask()
    if not np.any(sel):
        return {}
    w = frf.omega_rad_s
    dm = np.abs(_frf_delta_all(frf, nom, md))
    out = {"frf": tau_for_delta(w[sel], dm[sel], model_delay_s=md,
                                source=f"measured FRF on the coherent band ({int(sel.sum())} points)", **kw)}
    strong = sel & (frf.coherence >= trusted_coherence) if frf.coherence is not None else sel
    if np.any(strong):
        out["frf_trusted"] = tau_for_delta(w[strong], dm[strong], model_delay_s=md, source=(
            f"measured FRF where gamma^2 >= {trusted_coherence:g} ({int(strong.sum())} points)"), **kw)
    return out


def robust_taus(point: Model, draws: Sequence[Model], *, margin: float = DEFAULT_MARGIN,
                a0: float = 1.0, a1: float = 2.0, dt_s: float | None = None,
                min_tau_s: float = 0.0, frf: FrequencyResponse | MeasuredFrf | None = None,
                nominal: Model | None = None, trusted_coherence: float = FRF_BOUND_COHERENCE
                ) -> dict[str, dict[str, RobustTau]]:
    """τ over the confidence region, for both DOB forms.

    Returns ``{form: {"point": …, "region": …[, "frf": …, "frf_trusted": …]}}``: ``point``
    uses the point estimate alone, ``region`` the worst case over the point and every
    draw, ``frf`` the measured Δ on the coherent band and ``frf_trusted`` on its points
    with ``γ² ≥ trusted_coherence`` (when ``frf`` is given and has them). ``nominal``
    defaults to the point estimate's shape (unit gain, no delay); ``dt_s`` (s) extends
    the grid past the control rate's Nyquist frequency. :func:`pick_tau` chooses among them.
    """
    w = analysis_grid(dt_s)
    nom = nominal or nominal_of(point)
    m = None if frf is None else (frf if isinstance(frf, MeasuredFrf) else MeasuredFrf.of(frf))
    out: dict[str, dict[str, RobustTau]] = {}
    for form in DOB_FORMS:
        md = 0.0 if form == "thesis" else point.delay_s
        kw: dict[str, Any] = {"form": form, "margin": margin, "a0": a0, "a1": a1, "min_tau_s": min_tau_s}
        env_p = np.abs(model_delta(w, point, nom, md))
        res = {"point": tau_for_delta(w, env_p, model_delay_s=md, source="point estimate", **kw),
               "region": tau_for_delta(w, region_envelope(w, point, draws, nom, md), model_delay_s=md,
                                       source=f"worst case over {len(draws)} bootstrap draws", **kw)}
        if m is not None:
            res.update(_frf_taus(m, nom, md, trusted_coherence, **kw))
        out[form] = res
    return out


def pick_tau(taus: dict[str, RobustTau]) -> tuple[RobustTau, str, float]:
    """The τ to use of one form's :func:`robust_taus`: ``(pick, bound_by, tau_min_s)``.

    The region's, or the trusted FRF's when that is larger; ``tau_min_s`` is the larger
    of the two bounds (s).
    """
    pick, why = taus["region"], "confidence region"
    trusted = taus.get("frf_trusted")
    if trusted is not None and trusted.tau_recommended_s > pick.tau_recommended_s:
        pick, why = trusted, "measured FRF (larger than the region's)"
    tau_min = max(taus["region"].tau_min_s, trusted.tau_min_s if trusted is not None else 0.0)
    return pick, why, tau_min


# ---------------------------------------------------------------------------------------
# The pure-delay analysis (hexdob-gcs analyze)
# ---------------------------------------------------------------------------------------

#: The delays (s) the ``analyze`` table always shows, besides the one asked for.
TABLE_DELAYS_S = (0.05, 0.10, 0.20)


def _full_loop_table(delay_s: float, taus_s: Sequence[float], tau_rec: float, q_a0: float, q_a1: float,
                     full_loop: tuple[TransferFunction, TransferFunction, float]) -> dict[str, Any]:
    nom, outer, tm = full_loop
    return {
        "model_delay_s": tm,
        "tau_min_s": tau_min_full_loop(delay_s, nom, outer, q_a0, q_a1, model_delay_s=tm),
        "hinf_at_recommended": hinf_delay_full_loop(delay_s, tau_rec, nom, outer, q_a0, q_a1,
                                                    model_delay_s=tm),
        "hinf": [{"tau_s": t, "norm": hinf_delay_full_loop(delay_s, t, nom, outer, q_a0, q_a1,
                                                           model_delay_s=tm)}
                 for t in taus_s],
    }


def delay_analysis(delay_s: float, taus_s: Sequence[float], q_a0: float, q_a1: float, margin: float,
                   full_loop: tuple[TransferFunction, TransferFunction, float] | None = None
                   ) -> dict[str, Any]:
    """Robust stability of the DOB against a pure delay: the ``analyze --json`` object.

    Parameters
    ----------
    delay_s
        The inner-loop delay Td the DOB does not model (s).
    taus_s
        Q-filter time constants to tabulate (s).
    q_a0, q_a1, margin
        Q-filter coefficients and the small-gain margin of the recommendation.
    full_loop
        ``(Λn, O, Td_model)``: the nominal, the outer position loop ``O(s) = C(s)/s²`` and
        the delay the DOB models (s); adds ``full_loop``, ``‖Δ·T‖∞`` with the position loop
        closed (see :func:`~hexdob_gcs.control.stability.hinf_delay_full_loop`).

    Returns
    -------
    dict
        ``tau_min_s`` (smallest stable τ), ``tau_recommended_s`` (smallest τ with
        ``‖Δ·Q‖∞ ≤ margin``), the Q bandwidth there (rad/s, Hz), ``hinf`` at each τ and
        ``table``: ``‖Δ·Q‖∞`` over τ for :data:`TABLE_DELAYS_S` and ``delay_s``.
    """
    delays = sorted(set(TABLE_DELAYS_S) | {delay_s})
    tau_min = tau_min_delay(delay_s, q_a0, q_a1)
    tau_rec = tau_recommended_delay(delay_s, q_a0, q_a1, margin)
    bw = q_bandwidth_rad_s(tau_rec, q_a0, q_a1)
    res: dict[str, Any] = {
        "delay_s": delay_s,
        "q_a0": q_a0,
        "q_a1": q_a1,
        "margin": margin,
        "tau_min_s": tau_min,
        "tau_recommended_s": tau_rec,
        "hinf_at_recommended": hinf_delay(delay_s, tau_rec, q_a0, q_a1),
        "q_bandwidth_rad_s": bw,
        "q_bandwidth_hz": bw / (2.0 * math.pi),
        "hinf": [{"tau_s": t, "norm": hinf_delay(delay_s, t, q_a0, q_a1),
                  "q_bandwidth_rad_s": q_bandwidth_rad_s(t, q_a0, q_a1)} for t in taus_s],
        "table": [{"delay_s": d, "tau_min_s": tau_min_delay(d, q_a0, q_a1),
                   "norms": [{"tau_s": t, "norm": hinf_delay(d, t, q_a0, q_a1)} for t in taus_s]}
                  for d in delays],
    }
    if full_loop is not None:
        res["full_loop"] = _full_loop_table(delay_s, taus_s, tau_rec, q_a0, q_a1, full_loop)
    return res


def freq_data_analysis(w_rad_s: ArrayLike, delta: ArrayLike, taus_s: Sequence[float], q_a0: float,
                       q_a1: float, margin: float) -> dict[str, Any]:
    """``τ_min``, the τ for the margin and ``‖Δ·Q‖∞`` at each τ for a measured ``Δ(jω)``.

    ``delta`` is complex or its magnitude, at ``w_rad_s`` (rad/s). Raises ``ValueError``
    when no τ meets the bound (:func:`~hexdob_gcs.control.stability.tau_min_freq_data`).
    """
    return {
        "tau_min_s": tau_min_freq_data(w_rad_s, delta, q_a0, q_a1),
        "tau_recommended_s": tau_min_freq_data(w_rad_s, delta, q_a0, q_a1, level=margin),
        "hinf": [{"tau_s": t, "norm": hinf_freq_data(w_rad_s, delta, t, q_a0, q_a1)} for t in taus_s],
    }
