"""Identification of the inner (attitude) loop from flight data: command → response.

Pure: numpy and scipy only, no I/O, no clocks. The log readers at the edge
(:mod:`hexdob_gcs.identify.logs`) hand it plain arrays on the **vehicle's** clock
(seconds), one axis at a time (roll or pitch, radians); everything here returns frozen
dataclasses.

Pipeline (IDENTIFY.md):

1. :func:`resample` puts command and response on one uniform grid (the slower of the two
   rates, at most 100 Hz): the command by zero-order hold (setpoints are held between
   sends; the value over each grid interval is the one in force at its middle), the
   response by linear interpolation. Gaps longer than ``max_gap_samples``
   sample periods of either stream split the data into segments instead of being
   bridged; non-monotonic time is an :class:`IdentifyError` naming the index.
2. :func:`find_excitation` finds the manoeuvres (doublets, 3-2-1-1, steps, chirps): the
   stretches where the command departs from its own slow trend by more than
   ``min_amplitude_rad``; a log without enough of them is refused, saying what it found.
3. :func:`fit_model` fits one model by simulated output error (never one-step
   prediction: the DOB needs the simulation model), per manoeuvre window with a
   per-window offset:

   - ``"lag"``: ``K e^(−s·Td) / (T s + 1)``
   - ``"second-order"``: ``K ωn² e^(−s·Td) / (s² + 2ζωn s + ωn²)``
   - ``"pid"``: thesis eq. 2.18 from given attitude gains and inertia,
     ``K e^(−s·Td) (cD s² + cP s + cI) / (J s³ + cD s² + cP s + cI)``, fitting the delay
     and K (``fit_gain_scale=False``) or also the gain scale ``c``.

   The delay is searched on a grid of whole sample periods (the shape parameters
   optimised at each), refined by a parabola through the best three, then all parameters
   are polished jointly. A fractional delay is simulated exactly for a held (ZOH)
   command by splitting the input matrix over the sample (modified z-transform), so the
   cost is smooth in ``Td``.
4. :func:`select_model` fits every candidate on the fit manoeuvres and scores it on the
   held-out ones (every third manoeuvre): ``score = n_v·ln(RSS_v/n_v) + k·ln(n_v)``, the
   held-out error with BIC's parameter penalty; the lowest score wins.
5. :func:`bootstrap` refits on residual moving-block resamples (seeded generator
   injected) and gives percentile intervals for every parameter.
6. :func:`frequency_response`: Welch ``H = S_uy / S_uu`` and the coherence
   ``γ² = |S_uy|² / (S_uu S_yy)``, with the coherent band ``γ² ≥ 0.6``.

One module per stage: :mod:`.resample`, :mod:`.excitation`, :mod:`.model` (the models and
their discretisation), :mod:`.fit`, :mod:`.selection`, :mod:`.bootstrap`, :mod:`.frf`, and
:mod:`.axis` running them in turn; :mod:`.errors` holds the refusal. This package
re-exports their public names.

The robust choice of τ from the fitted model and its bootstrap draws is in
:mod:`hexdob_gcs.control.robust`.
"""

from hexdob_gcs.control.identify.axis import AxisResult, identify_axis
from hexdob_gcs.control.identify.bootstrap import Bootstrap, Interval, bootstrap
from hexdob_gcs.control.identify.errors import IdentifyError
from hexdob_gcs.control.identify.excitation import Excitation, Window, find_excitation
from hexdob_gcs.control.identify.fit import (
    WARMUP_S,
    Fit,
    WindowResponse,
    evaluate,
    fit_model,
    window_responses,
)
from hexdob_gcs.control.identify.frf import COHERENCE_MIN, FrequencyResponse, frequency_response
from hexdob_gcs.control.identify.model import MODEL_KINDS, Model, PidGains, delayed_zoh_filter
from hexdob_gcs.control.identify.resample import (
    MAX_RATE_HZ,
    Gap,
    Resampled,
    Segment,
    resample,
    resample_many,
)
from hexdob_gcs.control.identify.selection import Candidate, Selection, select_model, split_windows

__all__ = [
    "COHERENCE_MIN",
    "MAX_RATE_HZ",
    "MODEL_KINDS",
    "WARMUP_S",
    "AxisResult",
    "Bootstrap",
    "Candidate",
    "Excitation",
    "Fit",
    "FrequencyResponse",
    "Gap",
    "IdentifyError",
    "Interval",
    "Model",
    "PidGains",
    "Resampled",
    "Segment",
    "Selection",
    "Window",
    "WindowResponse",
    "bootstrap",
    "delayed_zoh_filter",
    "evaluate",
    "find_excitation",
    "fit_model",
    "frequency_response",
    "identify_axis",
    "resample",
    "resample_many",
    "select_model",
    "split_windows",
    "window_responses",
]
