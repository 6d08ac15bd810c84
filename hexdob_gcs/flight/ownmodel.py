"""The vehicle's own model: which inner-loop model the DOB flies on the vehicle connected,
and identification by default when there is none (``fly``, missions, the console).

:func:`choose` decides, once connected and before the controller is built, in this order:

1. **given**: a controller config the user gave sets the model (a key of
   :data:`hexdob_gcs.config.MODEL_KEYS`): flown as given, nothing looked up;
2. **stored**: the user's model store (:class:`hexdob_gcs.identify.store.ModelStore`)
   holds a model for this vehicle's identity whose parameter fingerprint still matches;
3. **shipped**: a model shipped in ``configs/models/`` for this vehicle (the bundled
   SITL's default airframe: the thesis vehicle, which the shipped controller config
   describes), fingerprint matching too;
4. otherwise the vehicle is new to the app: **identify** (the default) holds with the
   cascade alone (DOB off: never worse than the autopilot's own hold), identifies the
   attitude loop in flight after the take-off (:func:`identify_now`), switches to the DOB
   on the fitted model bumplessly and stores it; **cascade** (``--no-identify``, mission
   ``identify = "never"``) flies the cascade alone with a warning.

A stored model that cannot be used (not TOML, a field out of range, another vehicle's,
parameters changed, a vehicle that answers none of its attitude-loop parameters) is not
flown: the reason is reported and the next source is tried. Policy ``"config"`` (the
library's default, :func:`hexdob_gcs.flight.session.connect`) flies the controller config
as loaded, as before the store existed.

Every fit that passes its checks and is applied in flight (identification by default,
``fly --identify``, a mission step, the console's ``i``) is stored for the vehicle
(:func:`attach` hooks the vehicle's identification record).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hexdob_gcs.config import CONFIG_DIR, controller_config_paths, model_keys_set
from hexdob_gcs.flight.linkmodel import link_now
from hexdob_gcs.flight.models import link_info, param_fingerprint, vehicle_identity
from hexdob_gcs.identify.store import (
    LinkInfo,
    ModelStore,
    ParamFingerprint,
    StoredModel,
    StoreError,
    VehicleIdentity,
)
from hexdob_gcs.schema import ConfigError

log = logging.getLogger(__name__)

#: ``connect(model=...)``: the vehicle's own model (``auto``), the same without
#: identifying an unknown vehicle (``no-identify``), or the controller config as loaded.
POLICIES = ("auto", "no-identify", "config")
#: The models shipped with the app, one per vehicle it knows (the bundled SITL's default airframe).
SHIPPED_MODELS_DIR = CONFIG_DIR / "models"
#: What each source is called in the console and the summary.
SOURCE_NAMES = {"given": "given (--controller-config)", "stored": "from the model store",
                "shipped": "shipped for this vehicle", "identify": "none yet: identifying in flight",
                "identified": "identified in this flight", "cascade": "none: the cascade alone",
                "config": "the controller config", "no-dob": "no DOB flown"}


@dataclass
class ModelChoice:
    """Which model the DOB flies and why (:attr:`hexdob_gcs.flight.vehicle.Vehicle.model_choice`).

    ``source``: a key of :data:`SOURCE_NAMES`. ``path``: the model file flown (stored or
    shipped; None otherwise). ``notes``: why a stored model was not used, and the like.
    """

    source: str
    text: str
    path: Path | None = None
    saved_utc: str = ""
    identity: VehicleIdentity | None = None
    fingerprint: ParamFingerprint = field(default_factory=ParamFingerprint)
    link: LinkInfo = field(default_factory=LinkInfo)
    notes: list[str] = field(default_factory=list)
    stored_path: Path | None = None  #: where a model identified in this flight was stored
    #: the identification by default is checking its fit in flight before storing it
    verifying: bool = False
    fit: tuple[Any, ModelStore | None] | None = None  #: (the run, the store) while verifying
    #: the check of the fit against the cascade alone (:func:`verify_against_cascade`)
    verdict: dict[str, Any] | None = None
    #: round trip and jitter (s) of the link the flown model was made for (a stored
    #: model's measured link; 0: loopback, as the shipped and given models are made)
    made_for: tuple[float, float] = (0.0, 0.0)

    @property
    def identify_pending(self) -> bool:
        """The vehicle still needs its model identified in flight."""
        return self.source == "identify"

    @property
    def holds_dob_off(self) -> bool:
        """The DOB is held off until a model is identified (or for the whole flight)."""
        return self.source in ("identify", "cascade")

    @property
    def short(self) -> str:
        """A few words (at most some 20 characters) for the console: where the model flown comes
        from, and when."""
        day = self.saved_utc[:10]
        return {"given": f"given {self.path.name if self.path else ''}".strip(),
                "stored": f"stored {day}", "shipped": "shipped", "identify": "none: identifying",
                "identified": "fitted now" + (", stored" if self.stored_path else ""),
                "cascade": "none: cascade alone", "config": "from config", "no-dob": ""}.get(self.source, self.source)

    def as_dict(self) -> dict[str, Any]:
        ident = self.identity
        return {"source": self.source, "text": self.text, "path": str(self.path) if self.path else None,
                "saved_utc": self.saved_utc or None, "vehicle": ident.label if ident else None,
                "key": ident.key if ident else None, "fingerprint": self.fingerprint.digest or None,
                "notes": list(self.notes), "stored_path": str(self.stored_path) if self.stored_path else None,
                "verdict": self.verdict}


def _stored_text(stored: StoredModel, where: str) -> str:
    axes = ", ".join(f"{a.axis} {a.text()}" for a in stored.axes)
    return f"model {where} for {stored.key} (saved {stored.saved_utc}; {axes})"


def _try_store(store: ModelStore, identity: VehicleIdentity, fp: ParamFingerprint, where: str,
               notes: list[str]) -> StoredModel | None:
    """The model ``store`` holds for ``identity`` if it can be flown; else None, the reason
    appended to ``notes``."""
    try:
        stored = store.load(identity)
    except StoreError as exc:
        notes.append(f"the {where} model cannot be used: {exc}")
        return None
    if stored is None:
        return None
    ok, why = store.check(stored, fp)
    if not ok:
        notes.append(f"the {where} model for {stored.key} is not flown: {why}")
        return None
    return stored


async def choose(link: Any, policy: str, *, given: str | Path | Sequence[str | Path] | None,
                 store: ModelStore | None = None, shipped: ModelStore | None = None,
                 url: str = "", backend: str = "pymavlink", loop_rate_hz: float = 100.0) -> ModelChoice:
    """Which model to fly on the vehicle connected over ``link`` (see the module doc).

    Raises ``ValueError`` for an unknown ``policy``; :class:`ConfigError` for a given
    controller config that cannot be read (checked before the link opened, so not here).
    """
    if policy not in POLICIES:
        raise ValueError(f"model = {policy!r}: use one of {', '.join(POLICIES)}")
    if policy == "config":
        return ModelChoice("config", "the controller config's model")
    keys = model_keys_set(given)
    if keys:
        files = sorted({f for _, f in keys})
        return ModelChoice("given", f"the model given in {', '.join(files)} "
                           f"({', '.join(sorted({k for k, _ in keys}))})", path=Path(files[-1]))
    identity = await vehicle_identity(link)
    fp = await param_fingerprint(link)
    info = link_info(url, backend, loop_rate_hz)
    notes: list[str] = []
    if identity.weak:
        notes.append(f"the vehicle reports no uid (AUTOPILOT_VERSION): its model is kept under {identity.key}, "
                     "which alike vehicles on the same system id share")
    user = store if store is not None else ModelStore()
    for src, st, where in (("stored", user, "stored"),
                           ("shipped", shipped if shipped is not None else ModelStore(SHIPPED_MODELS_DIR),
                            "shipped")):
        got = _try_store(st, identity, fp, where, notes)
        if got is not None:
            made_for = tuple(x if math.isfinite(x) else 0.0 for x in (got.link.round_trip_s, got.link.jitter_s))
            return ModelChoice(src, _stored_text(got, where), got.path, got.saved_utc, identity, fp, info, notes,
                               made_for=(made_for[0], made_for[1]))
    return _without_model(policy, f"no model of {identity.label}", identity, fp, info, notes)


def _without_model(policy: str, lead: str, identity: VehicleIdentity | None, fp: ParamFingerprint,
                   info: LinkInfo, notes: list[str]) -> ModelChoice:
    """The choice for a vehicle with no model to fly: identify it (``auto``), or the cascade
    alone (``no-identify``); ``lead`` says why there is none."""
    if policy == "no-identify":
        return ModelChoice("cascade", f"{lead} and identification is off (--no-identify): flying the cascade "
                           "alone, without the DOB", None, "", identity, fp, info, notes)
    return ModelChoice("identify", f"{lead} yet: holding with the cascade alone (DOB off) and identifying it "
                       "after the take-off", None, "", identity, fp, info, notes)


def controller_paths(choice: ModelChoice, given: str | Path | Sequence[str | Path] | None) -> list[Path] | None:
    """The controller config files to build the controller from: the given ones (None:
    the default), then the stored or shipped model file when that is what is flown."""
    if choice.source not in ("stored", "shipped") or choice.path is None:
        return None
    return [*controller_config_paths(given), choice.path]


def fallback(choice: ModelChoice, exc: ConfigError, policy: str) -> ModelChoice:
    """The choice when the stored or shipped model file was refused by the controller config
    (out of range for it, a τ below its bound): identify (or the cascade) instead."""
    note = f"the {choice.source} model {choice.path} is refused by the controller config: {exc}"
    return _without_model(policy, "no usable model", choice.identity, choice.fingerprint, choice.link,
                          [*choice.notes, note])


# ---------------------------------------------------------------------------------------
# In flight
# ---------------------------------------------------------------------------------------


def attach(vehicle: Any, choice: ModelChoice, store: ModelStore | None = None) -> None:
    """Put ``choice`` on the vehicle, hold the DOB off while it says so, and store every fit
    applied in flight from now on (the vehicle's identification record)."""
    vehicle.model_choice = choice
    for note in choice.notes:
        vehicle.report("model", note, 4)
    has_dob = bool(getattr(vehicle.loop.controller, "has_dob", False))
    if not has_dob:
        choice.source, choice.text = "no-dob", f"controller {getattr(vehicle.loop.controller, 'name', '?')} flies no DOB"
        return
    if choice.holds_dob_off:
        vehicle.inhibit_dob(choice.text, 4)
        # a fit applied while the vehicle has no model of its own (the identification by
        # default, fly --identify, a mission step, the console's i) is checked against the
        # cascade alone before it is stored (check_fit)
        choice.verifying = True
    else:
        vehicle.report("model", f"DOB model: {choice.text}", 6)
    def on_result(run: Any) -> None:
        _after_fit(vehicle, run, store)

    vehicle.identifications.on_result = on_result


def _after_fit(vehicle: Any, run: Any, store: ModelStore | None) -> None:
    """A fit finished in flight: store it when applied, let the DOB fly it; else say what is flown."""
    choice: ModelChoice | None = getattr(vehicle, "model_choice", None)
    if choice is None:
        return
    if not getattr(run, "applied", False):
        if choice.holds_dob_off:
            why = getattr(run, "reason", "no model")
            vehicle.report("model", f"identification gave no model ({why}): the cascade alone flies on, "
                           "without the DOB; identify again (console i, fly --identify)", 4)
        return
    ctrl = vehicle.loop.controller
    choice.source = "identified"
    choice.text = (f"{ctrl.nominal.describe()} + {1e3 * float(ctrl.model_delay_s):.1f} ms delay, tau "
                   f"{float(ctrl.q_tau_s):.3f} s, identified in this flight")
    if choice.verifying:  # check_fit flies it against the cascade alone first, then stores it
        choice.fit = (run, store)
        if vehicle.dob_inhibited:
            vehicle.allow_dob(f"DOB on, on the vehicle's own model (checking it against the cascade alone): "
                              f"{choice.text}")
        return
    stored_at = _store(vehicle, run, choice, store)
    choice.path = choice.stored_path = stored_at
    if stored_at:
        choice.text += f", stored in {stored_at}"
    if vehicle.dob_inhibited:
        vehicle.allow_dob(f"DOB on, on the vehicle's own model: {choice.text}")


def _store(vehicle: Any, run: Any, choice: ModelChoice, store: ModelStore | None) -> Path | None:
    """Save an applied fit for the vehicle; the path, or None (reported) when it cannot be."""
    # the snippet of the fit as applied (``identify --write``'s text), else the result itself
    fit = run.snippet() if callable(getattr(run, "snippet", None)) else None
    fit = fit if fit is not None else getattr(run, "identify", None)
    if choice.identity is None or fit is None:
        return None
    st = store if store is not None else ModelStore()
    measured = link_now(vehicle.link) if hasattr(vehicle, "link") else None
    info = choice.link if measured is None else dataclasses.replace(choice.link, round_trip_s=measured[0],
                                                                    jitter_s=measured[1])
    try:
        path = st.save(choice.identity, fit, choice.fingerprint, info)
    except StoreError as exc:
        vehicle.report("model", f"the identified model is flown but not stored: {exc}", 4)
        return None
    vehicle.report("model", f"model stored for {choice.identity.key}: {path}", 6)
    return path


#: How often the identification by default tries when the wind stops it (no tilt margin in
#: the probe hold, a gust pushing it off during the manoeuvres), and the hold between tries (s).
IDENTIFY_TRIES = 3
IDENTIFY_RETRY_S = 7.0
#: Vehicle seconds the DOB flies the fitted model before it is judged (the blend settles).
VERIFY_SETTLE_S = 3.0
#: Vehicle seconds over which the DOB's hold is compared with the cascade alone's.
VERIFY_S = 10.0
#: The fitted model is kept when its hold's RMS error is at most this times the cascade
#: alone's in the probe hold before the identification, plus :data:`VERIFY_SLACK_M`.
VERIFY_RATIO = 1.3
VERIFY_SLACK_M = 0.03


async def identify_now(vehicle: Any) -> Any:
    """The identification by default: the default identify step (its probe hold chooses
    the amplitude from the wind's tilt margin, and measures the cascade alone's hold), the
    fit, the DOB switched on to it, then :func:`verify_against_cascade`: stored only when
    the DOB holds at least about as well as the cascade alone did. Returns the run
    (:class:`hexdob_gcs.flight.autoid.AutoIdResult`)."""
    from hexdob_gcs.flight import autoid

    vehicle.report("model", "identifying the vehicle's attitude loop (the cascade alone holds meanwhile)", 5)
    n0 = len(vehicle.steps)
    for attempt in range(1, IDENTIFY_TRIES + 1):
        run = await autoid.identify_in_flight(vehicle)
        if run.stats is not None:
            run.stats.name = "identify (auto)"
        if run.status != "aborted" or attempt == IDENTIFY_TRIES:
            break
        # not flown (the wind left no tilt margin) or stopped (a gust pushed it off): as a
        # pilot would, hold a while and try again
        vehicle.report("model", f"identification {attempt}/{IDENTIFY_TRIES} did not fly ({run.reason}); "
                       f"holding {IDENTIFY_RETRY_S:g} s, then trying again", 5)
        wait = await vehicle.hold(IDENTIFY_RETRY_S)
        wait.name = "identify wait (auto)"
    await check_fit(vehicle, n0)
    return run


async def check_fit(vehicle: Any, since: int = 0) -> bool | None:
    """After an identify step: when its fit was applied on a vehicle with no model of its
    own, :func:`verify_against_cascade` against the probe hold of the step (the first
    ``identify probe`` in ``vehicle.steps[since:]``). None when there was nothing to check."""
    choice: ModelChoice | None = getattr(vehicle, "model_choice", None)
    if choice is None or choice.fit is None:
        return None
    probe = next((st for st in reversed(vehicle.steps[since:]) if st.name == "identify probe"), None)
    return await verify_against_cascade(vehicle, choice, probe)


async def verify_against_cascade(vehicle: Any, choice: ModelChoice, probe: Any) -> bool:
    """Fly the fitted model :data:`VERIFY_SETTLE_S` + :data:`VERIFY_S` and compare its hold
    with the cascade alone's (:func:`verify_limit`): kept and stored when within the limit;
    otherwise the DOB is turned off again (bumpless), nothing is stored, and the reason is
    reported. True when kept."""
    assert choice.fit is not None
    run, store = choice.fit
    choice.fit = None
    samples: list[tuple[float, float, float]] = []
    remove = vehicle.loop.add_sample_listener(lambda s: _keep_dhat(samples, s))
    try:
        settle = await vehicle.hold(VERIFY_SETTLE_S)
        settle.name = "verify settle (auto)"
        verify_from = len(samples)
        st = await vehicle.hold(VERIFY_S)
    finally:
        remove()
    st.name = "verify (auto)"
    probe_rms = float(getattr(probe, "rms_err_m", math.nan)) if probe is not None else math.nan
    # a fraction of a second of simulation: off the event loop, so the control loop runs on
    predicted = await asyncio.to_thread(predicted_cascade_rms, vehicle.loop.controller, samples, verify_from)
    rms = float(st.rms_err_m)
    limit = verify_limit(probe_rms, predicted)
    kept = not (math.isfinite(limit) and rms > limit)
    choice.verdict = {"dob_rms_m": rms, "cascade_rms_m": probe_rms, "predicted_cascade_rms_m": predicted,
                      "limit_m": limit, "kept": kept}
    cascade = _cascade_words(probe_rms, predicted)
    if not kept:
        choice.source = "cascade"
        choice.text = (f"the fitted model held {rms:.3f} m RMS, the cascade alone {cascade} (limit "
                       f"{limit:.3f} m): flying the cascade alone, the model not stored; re-identify (console i, "
                       "fly --identify) or give a model with --controller-config")
        vehicle.inhibit_dob(f"model check: {choice.text}", 4)
        return False
    choice.verifying = False
    stored_at = _store(vehicle, run, choice, store)
    choice.path = choice.stored_path = stored_at
    against = f"{rms:.3f} m RMS against the cascade alone's {cascade}" if math.isfinite(limit) else \
        f"{rms:.3f} m RMS (no cascade hold to compare with)"
    choice.text += f", holding {against}" + (f", stored in {stored_at}" if stored_at else "")
    vehicle.report("model", f"model check passed: {against}", 6)
    return True


#: In the verify hold's own wind the DOB must hold to at most this fraction of what the
#: cascade alone would have (:func:`predicted_cascade_rms`). A DOB on its vehicle's model
#: holds to 0.1-0.3 of the cascade in a real wind (the thesis's 0.13, ArduPilot's sine
#: 0.2, its gust 0.3); an estimate that wanders with no wind behind it (a model wrong at
#: low frequency) is a disturbance the DOB itself adds, and its hold is then about what the
#: cascade alone would have flown against it (a ratio near 1).
VERIFY_WIND_RATIO = 0.6


def verify_limit(probe_rms_m: float, predicted_rms_m: float) -> float:
    """The largest hold RMS (m) the fitted model may fly in its check and be kept.

    The larger of ``VERIFY_RATIO × probe + VERIFY_SLACK_M`` (about as well as the cascade
    alone held in the identify step's probe hold: same point, the wind of a few seconds
    before) and ``VERIFY_WIND_RATIO × predicted`` (clearly better than the cascade alone
    would have held in the wind the verify hold itself met, as the DOB's estimate below
    :data:`VERIFY_WIND_OMEGA` saw it: a gust in one hold and not the other is so compared
    with itself, and the DOB's own ringing, if the model is wrong, is above that band and
    no excuse). NaN (no check possible) when neither is known."""
    parts = []
    if math.isfinite(probe_rms_m):
        parts.append(VERIFY_RATIO * probe_rms_m + VERIFY_SLACK_M)
    if math.isfinite(predicted_rms_m):
        parts.append(VERIFY_WIND_RATIO * predicted_rms_m)
    return max(parts) if parts else math.nan


#: The band (rad/s) of the DOB's estimate taken as the wind in :func:`predicted_cascade_rms`:
#: gusts and the wind's slow swings are below it, the inner loop's own frequencies (where
#: a wrong model rings, 1 Hz and up) above.
VERIFY_WIND_OMEGA = 2.0 * math.pi * 0.5


def _keep_dhat(samples: list[tuple[float, float, float]], sample: Any) -> None:
    diag = sample.diag
    if diag is not None and math.isfinite(sample.t_s):
        d = diag.d_hat_m_s2
        if math.isfinite(d[0]) and math.isfinite(d[1]):
            samples.append((float(sample.t_s), float(d[0]), float(d[1])))


def predicted_cascade_rms(controller: Any, samples: Sequence[tuple[float, float, float]], start: int = 0) -> float:
    """The horizontal RMS error (m) the cascade alone would have held in the wind of
    ``samples[start:]`` (vehicle time s, d̂ north, d̂ east, m/s²): d̂ resampled at the
    control period, low-passed at :data:`VERIFY_WIND_OMEGA`, and flown by the same position
    loop and limits on the fitted inner loop
    (:func:`hexdob_gcs.control.axis_sim.cascade_hold_error`); the filter and the cascade's
    integrator start settled on the mean d̂ of the samples before ``start``. NaN with too few samples
    (or none before ``start``)."""
    from hexdob_gcs.control.axis_sim import cascade_hold_error, lowpass

    arr = _ordered(samples)
    if arr.shape[0] < 20 or not 0 <= start < arr.shape[0] - 1:
        return math.nan
    t = arr[:, 0]
    dt = float(controller.dt_s)
    grid = np.arange(t[0], t[-1], dt)
    first = int(np.searchsorted(grid, float(samples[start][0])))
    if grid.size - first < 20 or first < 1:
        return math.nan
    delay = float(controller.model_delay_s) or float(controller.analysis_delay_s)
    err_sq = np.zeros(grid.size - first)
    for axis in (1, 2):
        raw = np.interp(grid, t, arr[:, axis])
        before = float(np.mean(raw[:first]))
        d = lowpass(raw[first:], dt, VERIFY_WIND_OMEGA, x0=before)
        try:
            e = cascade_hold_error(controller.gains, controller.limits, dt, controller.nominal, delay,
                                   d, settled_m_s2=before)
        except (ValueError, np.linalg.LinAlgError) as exc:
            log.warning("cascade prediction failed: %s", exc)
            return math.nan
        err_sq += e * e
    return float(np.sqrt(np.mean(err_sq)))


def _ordered(samples: Sequence[tuple[float, float, float]]) -> Any:
    """``samples`` as an array sorted by time, repeated times dropped."""
    arr = np.asarray(samples, dtype=float).reshape(-1, 3)
    arr = arr[np.argsort(arr[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(arr[:, 0]) > 0.0]) if arr.shape[0] else np.zeros(0, dtype=bool)
    return arr[keep]


def _cascade_words(probe_rms: float, predicted: float) -> str:
    parts = []
    if math.isfinite(probe_rms):
        parts.append(f"{probe_rms:.3f} m in the probe hold")
    if math.isfinite(predicted):
        parts.append(f"{predicted:.3f} m in this hold's wind")
    return ", ".join(parts) if parts else "unknown"


def pending(vehicle: Any) -> bool:
    """The vehicle flies without its model and identification by default is on."""
    choice: ModelChoice | None = getattr(vehicle, "model_choice", None)
    return choice is not None and choice.identify_pending and not _ran_since(vehicle)


def _ran_since(vehicle: Any) -> bool:
    return bool(getattr(vehicle.identifications, "runs", None))
