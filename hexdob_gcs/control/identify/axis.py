"""The whole pipeline on one axis (:func:`identify_axis`): stages 1 to 6 in turn."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from hexdob_gcs.control.identify.bootstrap import Bootstrap, bootstrap
from hexdob_gcs.control.identify.excitation import Excitation, find_excitation
from hexdob_gcs.control.identify.fit import Fit
from hexdob_gcs.control.identify.frf import FrequencyResponse, frequency_response
from hexdob_gcs.control.identify.model import PidGains
from hexdob_gcs.control.identify.resample import Resampled, resample_many
from hexdob_gcs.control.identify.selection import Selection, select_model


@dataclass(frozen=True)
class AxisResult:
    """Everything identified on one axis."""

    axis: str
    data: Resampled
    excitation: Excitation
    selection: Selection
    chosen: Fit
    bootstraps: dict[str, Bootstrap]
    frf: FrequencyResponse


def identify_axis(
    axis: str,
    series: Sequence[tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike]],
    rng: np.random.Generator,
    *,
    kinds: Sequence[str] = ("lag", "second-order"),
    force: str | None = None,
    pid: PidGains | None = None,
    fit_gain_scale: bool = True,
    n_draws: int = 200,
    level: float = 0.95,
    rate_hz: float | None = None,
    max_delay_s: float = 0.5,
    bootstrap_all: bool = False,
    known_s: Sequence[tuple[float, float]] | None = None,
) -> AxisResult:
    """Resample, find the excitation, fit and select, bootstrap and estimate the FRF.

    ``series`` holds one ``(t_cmd_s, cmd_rad, t_resp_s, resp_rad)`` per log (vehicle
    clock, s; rad).

    ``force`` picks the reported model regardless of the selection (``--model``); the
    selection is still run and reported. ``bootstrap_all`` bootstraps every candidate
    (their intervals are reported too), else only the chosen one. ``known_s``: the
    manoeuvres' spans when the flight logged them (:func:`find_excitation`).
    """
    data = resample_many(series, rate_hz=rate_hz)
    exc = find_excitation(data, known_s=known_s)
    kinds = list(kinds)
    if force is not None and force not in kinds:
        kinds.append(force)
    sel = select_model(data, exc, kinds, pid=pid, fit_gain_scale=fit_gain_scale,
                       max_delay_s=max_delay_s)
    chosen_kind = force or sel.chosen
    chosen = sel.candidate(chosen_kind).fit_all
    boots = {}
    for c in sel.candidates:
        if bootstrap_all or c.kind == chosen_kind:
            boots[c.kind] = bootstrap(c.fit_all, data, exc.windows, rng, n_draws=n_draws, level=level,
                                      fit_gain_scale=fit_gain_scale, max_delay_s=max_delay_s)
    frf = frequency_response(data)
    return AxisResult(axis, data, exc, sel, chosen, boots, frf)
