"""Stage 4: the model kind chosen on held-out manoeuvres (:func:`select_model`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from hexdob_gcs.control.identify.errors import IdentifyError
from hexdob_gcs.control.identify.excitation import Excitation
from hexdob_gcs.control.identify.fit import Fit, evaluate, fit_model, fit_windows, stack_windows
from hexdob_gcs.control.identify.model import PidGains
from hexdob_gcs.control.identify.resample import Resampled


@dataclass(frozen=True)
class Candidate:
    """One model kind: fitted on the fit manoeuvres, scored on the held-out ones, and
    refitted on all of them (``fit_all``, the estimate that is reported)."""

    kind: str
    fit: Fit  # on the fit windows
    validation: Fit  # the fit-window model on the held-out windows
    score: float  # n_v ln(RSS_v / n_v) + k ln(n_v)
    fit_all: Fit


@dataclass(frozen=True)
class Selection:
    candidates: tuple[Candidate, ...]
    chosen: str
    reason: str
    fit_windows: tuple[int, ...]
    validation_windows: tuple[int, ...]

    def candidate(self, kind: str) -> Candidate:
        for c in self.candidates:
            if c.kind == kind:
                return c
        raise KeyError(kind)


def split_windows(n: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Fit / validation indices: every third manoeuvre (the 2nd, 5th, …) is held out."""
    if n < 2:
        raise IdentifyError("excitation", "need at least 2 manoeuvres to hold one out")
    val = tuple(i for i in range(n) if i % 3 == 1)
    fit = tuple(i for i in range(n) if i % 3 != 1)
    return fit, val


def select_model(
    data: Resampled,
    exc: Excitation,
    kinds: Sequence[str] = ("lag", "second-order"),
    *,
    pid: PidGains | None = None,
    fit_gain_scale: bool = True,
    max_delay_s: float = 0.5,
) -> Selection:
    """Fit each kind on the fit manoeuvres, score it on the held-out ones, refit on all.

    The criterion: the lowest ``n_v·ln(RSS_v/n_v) + k·ln(n_v)`` over the held-out samples
    (``k`` = fitted parameters of the model): the held-out error, penalised per parameter
    as BIC does, so a richer model must earn its extra parameters on data it never saw.
    """
    wins = exc.windows
    fit_i, val_i = split_windows(len(wins))
    out = []
    for kind in kinds:
        f = fit_model(kind, data, [wins[i] for i in fit_i], pid=pid, fit_gain_scale=fit_gain_scale,
                      max_delay_s=max_delay_s)
        v = evaluate(f.model, data, [wins[i] for i in val_i])
        k = f.model.n_params
        score = v.n * math.log(max(v.rss, 1e-300) / v.n) + k * math.log(v.n)
        all_win = stack_windows(data, wins)
        fa = fit_windows(kind, all_win, pid=pid, fit_gain_scale=fit_gain_scale,
                          max_delay_s=max_delay_s, start=f.model)
        out.append(Candidate(kind, f, v, float(score), fa))
    best = min(out, key=lambda c: (c.score, kinds.index(c.kind)))
    parts = [f"{c.kind}: held-out NRMSE {c.validation.nrmse:.3f} (VAF {c.validation.vaf_pct:.1f} %), "
             f"{c.fit.model.n_params} parameters, score {c.score:.1f}" for c in out]
    reason = (f"{best.kind} has the lowest held-out score n_v ln(RSS_v/n_v) + k ln(n_v) on "
              f"{len(val_i)} held-out manoeuvre(s) ({'; '.join(parts)})")
    return Selection(tuple(out), best.kind, reason, fit_i, val_i)
