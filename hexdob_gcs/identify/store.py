"""The per-vehicle model store: one plain TOML file per vehicle in the user's data directory.

A stored model is the snippet ``hexdob-gcs identify --write`` writes (its ``[controller]``
table, which ``--controller-config`` reads, and its ``[identify]`` table, which ``analyze
--model`` reads) followed by a ``[model]`` table of metadata:

``[model]``
    ``schema`` (:data:`SCHEMA`), ``key`` (the file's name), ``saved_utc`` (ISO 8601, UTC);
``[model.vehicle]``
    the :class:`VehicleIdentity` it was identified on: ``autopilot``, ``system_id``,
    ``uid`` / ``uid2`` (hex strings, ``""`` when the vehicle reports none), ``weak``,
    ``label``, ``note`` and ``[model.vehicle.frame]`` (the frame parameters of a vehicle
    without a uid);
``[model.link]``
    the link it was flown over (:class:`LinkInfo`: URL scheme, backend, loop rate in Hz);
``[model.axes.<axis>]``
    per axis the fit's ``status``, model ``kind``, ``delay_s`` with its bootstrap
    interval ``delay_low_s`` / ``delay_high_s`` (s) and the held-out fit quality
    (``nrmse``, ``vaf_pct``); ``nan`` where the source (a snippet) does not say;
``[model.fingerprint]``
    the :class:`ParamFingerprint` of the vehicle's attitude-loop parameters: ``digest``
    and, in ``[model.fingerprint.params]``, the values it was made from, so a mismatch
    names the parameters that changed.

Where: ``$HEXDOB_MODEL_STORE`` when set (tests point it at a temporary folder), else
``models/`` in ``platformdirs.user_data_dir("hexdob-gcs")`` (``~/.local/share/hexdob-gcs``
on Linux). Pure file I/O: no asyncio, no MAVLink (:mod:`hexdob_gcs.flight.models` reads
the identity and the parameters from a connected vehicle).

A file that cannot be used (not TOML, a missing field, a model outside the controller
config's ranges, checked by :func:`hexdob_gcs.config.load_controller_config` itself)
raises :class:`StoreError` naming the file, the field and the fix; :meth:`ModelStore.list`
reports such files as entries with an ``error`` instead of failing the whole listing.

The identity, the fingerprint and the link are :mod:`hexdob_gcs.identify.vehicle`'s
values, re-exported here.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hexdob_gcs.config import load_controller_config
from hexdob_gcs.identify.logs import LogError
from hexdob_gcs.identify.result import AXES
from hexdob_gcs.identify.snippet import result_from_snippet_text, snippet_text, toml_value
from hexdob_gcs.identify.vehicle import (
    AUTOPILOT_NAMES,
    FINGERPRINT_EXCLUDED,
    FINGERPRINT_PATTERNS,
    FRAME_PARAMS,
    LinkInfo,
    ParamFingerprint,
    VehicleIdentity,
    fingerprint_changes,
    fingerprint_of,
    float32_text,
    sanitise_key,
    shapes_attitude,
)
from hexdob_gcs.schema import ConfigError

__all__ = [
    "ENV_VAR", "FINGERPRINT_EXCLUDED", "FINGERPRINT_PATTERNS", "FRAME_PARAMS", "SCHEMA", "AxisSummary",
    "LinkInfo", "ModelStore", "ParamFingerprint", "StoreError", "StoredModel", "UnknownModel",
    "VehicleIdentity", "check_fingerprint", "default_root", "fingerprint_changes", "fingerprint_of",
    "float32_text", "read_model_file", "shapes_attitude",
]

#: Schema name of the ``[model]`` table.
SCHEMA = "hexdob-model/1"
#: The environment variable that overrides the store's folder.
ENV_VAR = "HEXDOB_MODEL_STORE"
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


class StoreError(ValueError):
    """A store file (or a model to store) that cannot be used.

    ``path`` names the file, ``field`` the TOML key path (``""``: the whole file),
    ``problem`` what is wrong and ``fix`` what to do; the message holds all four.
    """

    def __init__(self, path: str | Path, field: str, problem: str, fix: str) -> None:
        self.path = str(path)
        self.field = field
        self.problem = problem
        self.fix = fix
        where = f"{self.path}: {field}: " if field else f"{self.path}: "
        super().__init__(f"{where}{problem}; {fix}" if fix else f"{where}{problem}")


class UnknownModel(StoreError, LookupError):
    """No stored model under this key; ``known`` lists the keys there are."""

    def __init__(self, root: Path, key: str, known: Sequence[str]) -> None:
        self.key = key
        self.known = list(known)
        listing = ", ".join(self.known) if self.known else "the store is empty"
        super().__init__(root, "", f"no stored model {key!r} (known: {listing})",
                         "see `hexdob-gcs models list`")


# ---------------------------------------------------------------------------------------
# Values
# ---------------------------------------------------------------------------------------


def _toml_key(name: str) -> str:
    return name if _BARE_KEY.match(name) else toml_value(name)


def _now_utc() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def check_fingerprint(stored: StoredModel, fingerprint: ParamFingerprint | str) -> tuple[bool, str]:
    """Whether ``stored`` may be flown on a vehicle whose parameters give ``fingerprint``.

    Returns ``(ok, why)``. Not ok when either fingerprint is unknown (the model cannot be
    checked) or they differ; ``why`` then names the changed parameters (with a bare
    digest string: only that they differ) and says to re-identify.
    """
    fp = fingerprint if isinstance(fingerprint, ParamFingerprint) else ParamFingerprint(str(fingerprint))
    old = stored.fingerprint
    when = f"identified {stored.saved_utc}"
    if not old.known:
        return False, (f"the stored model ({when}) has no parameter fingerprint: it cannot be checked "
                       "against the vehicle; re-identify")
    if not fp.known:
        return False, ("the vehicle's attitude-loop parameters could not be read: the stored model "
                       f"({when}) cannot be checked; re-identify, or give the model with --controller-config")
    if fp.digest == old.digest:
        return True, f"parameters unchanged since the model was {when} (fingerprint {old.digest})"
    changes = fingerprint_changes(old, fp) if fp.params else []
    what = "; ".join(changes) if changes else f"fingerprint {old.digest} -> {fp.digest}"
    return False, (f"the vehicle's attitude-loop parameters changed since the model was {when}: {what}; "
                   "re-identify")


# ---------------------------------------------------------------------------------------
# Stored models
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisSummary:
    """One axis of a stored fit: ``status`` (``ok``/``refused``), model ``kind``, delay
    and its interval (s), held-out ``nrmse`` and ``vaf_pct`` (%); ``nan`` where unknown."""

    axis: str
    status: str
    kind: str = ""
    delay_s: float = float("nan")
    delay_low_s: float = float("nan")
    delay_high_s: float = float("nan")
    nrmse: float = float("nan")
    vaf_pct: float = float("nan")
    reason: str = ""

    def text(self) -> str:
        """``lag 79 ms [78, 80]`` / ``refused``."""
        if self.status != "ok":
            return "refused"
        txt = f"{self.kind} {1e3 * self.delay_s:.0f} ms" if math.isfinite(self.delay_s) else self.kind
        if math.isfinite(self.delay_low_s) and math.isfinite(self.delay_high_s):
            txt += f" [{1e3 * self.delay_low_s:.0f}, {1e3 * self.delay_high_s:.0f}]"
        return txt


@dataclass(frozen=True)
class StoredModel:
    """A model file of the store, read and checked (or, from :meth:`ModelStore.list`, a
    file that could not be: ``error`` says why and the other fields are empty)."""

    key: str
    path: Path
    identity: VehicleIdentity | None = None
    saved_utc: str = ""
    axes: tuple[AxisSummary, ...] = ()
    link: LinkInfo = field(default_factory=LinkInfo)
    fingerprint: ParamFingerprint = field(default_factory=ParamFingerprint)
    controller: Mapping[str, Any] = field(default_factory=dict)
    text: str = ""
    error: str = ""

    @property
    def ok(self) -> bool:
        return not self.error

    @property
    def q_tau_s(self) -> float:
        """The Q-filter τ of the stored ``[controller]`` table (s; nan when it has none)."""
        v = self.controller.get("q_tau_s")
        return float(v) if isinstance(v, int | float) else float("nan")

    def axis(self, name: str) -> AxisSummary | None:
        return next((a for a in self.axes if a.axis == name), None)

    def as_dict(self) -> dict[str, Any]:
        """Plain data (``models list/show --json``)."""
        ident = self.identity
        return {
            "key": self.key, "path": str(self.path), "error": self.error or None,
            "vehicle": None if ident is None else {
                "label": ident.label, "autopilot": ident.autopilot, "system_id": ident.system_id,
                "uid": f"{ident.uid:#x}" if ident.uid else "", "uid2": ident.uid2, "weak": ident.weak,
                "frame": dict(ident.frame), "note": ident.note},
            "saved_utc": self.saved_utc,
            "axes": {a.axis: {"status": a.status, "kind": a.kind, "delay_s": a.delay_s,
                              "delay_interval_s": [a.delay_low_s, a.delay_high_s], "nrmse": a.nrmse,
                              "vaf_pct": a.vaf_pct, "reason": a.reason} for a in self.axes},
            "link": {"scheme": self.link.scheme, "backend": self.link.backend,
                     "loop_rate_hz": self.link.loop_rate_hz, "round_trip_s": self.link.round_trip_s,
                     "jitter_s": self.link.jitter_s},
            "fingerprint": {"digest": self.fingerprint.digest, "params": self.fingerprint.values},
            "controller": dict(self.controller),
        }


def _axes_of_result(res: Mapping[str, Any]) -> tuple[AxisSummary, ...]:
    """Per axis of an identify result: kind, delay, its interval and the held-out fit."""
    out = []
    for ax, a in res["axes"].items():
        if a.get("status") != "ok":
            out.append(AxisSummary(ax, "refused", reason=str(a.get("reason", ""))))
            continue
        m = a["model"]
        iv = (a.get("intervals") or {}).get("delay_s") or {}
        cand = ((a.get("selection") or {}).get("candidates") or {}).get(m["kind"]) or {}
        val = cand.get("validation") or {}
        nan = float("nan")
        out.append(AxisSummary(ax, "ok", str(m["kind"]), float(m["delay_s"]), float(iv.get("low", nan)),
                               float(iv.get("high", nan)), float(val.get("nrmse", nan)),
                               float(val.get("vaf_pct", nan))))
    return tuple(out)


def model_table_text(key: str, identity: VehicleIdentity, axes: Sequence[AxisSummary],
                     fingerprint: ParamFingerprint, link: LinkInfo, saved_utc: str) -> str:
    """The ``[model]`` table (see the module docstring) as TOML text."""
    lines = ["", "# Stored by hexdob-gcs's model store (`hexdob-gcs models show " + key + "`).",
             "[model]", f"schema = {toml_value(SCHEMA)}", f"key = {toml_value(key)}",
             f"saved_utc = {toml_value(saved_utc)}",
             "", "[model.vehicle]", f"autopilot = {toml_value(identity.autopilot)}",
             f"system_id = {identity.system_id}", f"uid = {toml_value(f'{identity.uid:#x}' if identity.uid else '')}",
             f"uid2 = {toml_value(identity.uid2)}", f"weak = {toml_value(identity.weak)}",
             f"label = {toml_value(identity.label)}", f"note = {toml_value(identity.note)}",
             "", "[model.vehicle.frame]", *[f"{_toml_key(n)} = {toml_value(v)}" for n, v in identity.frame],
             "", "[model.link]", f"scheme = {toml_value(link.scheme)}", f"backend = {toml_value(link.backend)}",
             f"loop_rate_hz = {toml_value(float(link.loop_rate_hz))}",
             *[f"{k} = {toml_value(round(float(v), 4))}"
               for k, v in (("round_trip_s", link.round_trip_s), ("jitter_s", link.jitter_s)) if math.isfinite(v)]]
    for a in axes:
        lines += ["", f"[model.axes.{a.axis}]", f"status = {toml_value(a.status)}", f"kind = {toml_value(a.kind)}",
                  *[f"{k} = {toml_value(float(getattr(a, k)))}"
                    for k in ("delay_s", "delay_low_s", "delay_high_s", "nrmse", "vaf_pct")],
                  f"reason = {toml_value(a.reason)}"]
    lines += ["", "[model.fingerprint]", f"digest = {toml_value(fingerprint.digest)}",
              "", "[model.fingerprint.params]",
              *[f"{_toml_key(n)} = {float32_text(v)}" for n, v in fingerprint.params]]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------
# Reading a model file
# ---------------------------------------------------------------------------------------


class _Reader:
    """Reads the fields of one model file; every problem is a :class:`StoreError`
    naming ``path``, the field and ``fix``."""

    def __init__(self, path: Path, fix: str) -> None:
        self.path = path
        self.fix = fix

    def fail(self, where: str, problem: str) -> StoreError:
        return StoreError(self.path, where, problem, self.fix)

    def table(self, parent: Mapping[str, Any], name: str, where: str) -> dict[str, Any]:
        v = parent.get(name)
        if not isinstance(v, dict):
            raise self.fail(f"{where}.{name}" if where else name,
                            "missing" if v is None else f"expected a table, got {type(v).__name__}")
        return v

    def get(self, t: Mapping[str, Any], name: str, kind: type | tuple[type, ...], where: str) -> Any:
        v = t.get(name)
        if v is None:
            raise self.fail(f"{where}.{name}", "missing")
        if isinstance(v, bool) and kind is not bool or not isinstance(v, kind):
            raise self.fail(f"{where}.{name}", f"expected {getattr(kind, '__name__', kind)}, "
                                               f"got {type(v).__name__} {v!r}")
        return v

    def number(self, t: Mapping[str, Any], name: str, where: str) -> float:
        return float(self.get(t, name, (int, float), where))

    def text(self, src: Path) -> tuple[str, dict[str, Any]]:
        """The text of ``src`` (the file itself, or the file being written) and its TOML."""
        try:
            text = src.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise self.fail("", f"cannot read it ({exc})") from None
        try:
            return text, tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise self.fail("", f"not valid TOML ({exc})") from None

    def identity(self, model: Mapping[str, Any]) -> VehicleIdentity:
        w = "model.vehicle"
        v = self.table(model, "vehicle", "model")
        ap = self.get(v, "autopilot", str, w)
        if ap not in AUTOPILOT_NAMES:
            raise self.fail(f"{w}.autopilot", f"{ap!r} is not one of {', '.join(AUTOPILOT_NAMES)}")
        sid = self.get(v, "system_id", int, w)
        if not 0 <= sid <= 255:
            raise self.fail(f"{w}.system_id", f"{sid} is not a MAVLink system id (0..255)")
        uid_text = self.get(v, "uid", str, w)
        uid2 = self.get(v, "uid2", str, w)
        try:
            uid = int(uid_text, 16) if uid_text else 0
            bytes.fromhex(uid2)
        except ValueError:
            raise self.fail(f"{w}.uid", f"{uid_text!r} / {uid2!r} is not hex") from None
        if not 0 <= uid < 2**64:
            raise self.fail(f"{w}.uid", f"{uid_text} is not a 64-bit uid")
        frame_t = v.get("frame", {})
        if not isinstance(frame_t, dict) or not all(isinstance(x, int | float) and not isinstance(x, bool)
                                                    for x in frame_t.values()):
            raise self.fail(f"{w}.frame", "expected a table of parameter values")
        note = v.get("note", "")
        return VehicleIdentity.from_vehicle(ap, sid, uid=uid, uid2=uid2, frame=frame_t,
                                            note=note if isinstance(note, str) else "")

    def fingerprint(self, model: Mapping[str, Any]) -> ParamFingerprint:
        w = "model.fingerprint"
        t = self.table(model, "fingerprint", "model")
        digest = self.get(t, "digest", str, w)
        params = t.get("params", {})
        if not isinstance(params, dict) or not all(isinstance(x, int | float) and not isinstance(x, bool)
                                                   for x in params.values()):
            raise self.fail(f"{w}.params", "expected a table of parameter values")
        fp = fingerprint_of(params)
        if fp.digest != digest or len(fp.params) != len(params):
            raise self.fail(f"{w}.digest", f"{digest!r} is not the digest of the parameters stored with it "
                                           f"({fp.digest or 'none'}): edited by hand?")
        return fp

    def link(self, model: Mapping[str, Any]) -> LinkInfo:
        t = self.table(model, "link", "model")
        rate = self.number(t, "loop_rate_hz", "model.link")
        if not (math.isfinite(rate) and 0.0 < rate <= 10000.0):
            raise self.fail("model.link.loop_rate_hz", f"{rate!r} is not a loop rate in (0, 10000] Hz")
        measured = []
        for k in ("round_trip_s", "jitter_s"):  # optional: a model stored before the link was measured has none
            v = self.number(t, k, "model.link") if k in t else math.nan
            if k in t and not (math.isfinite(v) and 0.0 <= v <= 10.0):
                raise self.fail(f"model.link.{k}", f"{v!r} is not a link delay in [0, 10] s")
            measured.append(v)
        return LinkInfo(self.get(t, "scheme", str, "model.link"), self.get(t, "backend", str, "model.link"), rate,
                        *measured)

    def axes(self, model: Mapping[str, Any]) -> tuple[AxisSummary, ...]:
        t = self.table(model, "axes", "model")
        out = []
        for ax, a in t.items():
            w = f"model.axes.{ax}"
            if ax not in AXES or not isinstance(a, dict):
                raise self.fail(w, f"not an axis table (axes are {', '.join(AXES)})")
            status = self.get(a, "status", str, w)
            if status not in ("ok", "refused"):
                raise self.fail(f"{w}.status", f"{status!r} is neither 'ok' nor 'refused'")
            nums = {k: self.number(a, k, w) for k in ("delay_s", "delay_low_s", "delay_high_s", "nrmse", "vaf_pct")}
            out.append(AxisSummary(ax, status, self.get(a, "kind", str, w), **nums,
                                   reason=str(a.get("reason", ""))))
        if not any(a.status == "ok" for a in out):
            raise self.fail("model.axes", "no fitted axis")
        return tuple(out)

    def controller(self, raw: Mapping[str, Any], source: Path | None = None) -> dict[str, Any]:
        """The ``[controller]`` table, validated by the controller config's own loader."""
        table = self.table(raw, "controller", "")
        try:
            load_controller_config(source or self.path)
        except ConfigError as exc:
            raise self.fail(exc.key_path or "controller", exc.message) from None
        return table


def read_model_file(path: str | Path, fix: str, *, validate_from: Path | None = None) -> StoredModel:
    """Read and check one model file (see the module docstring for its fields).

    ``fix`` is what the error says to do; ``validate_from`` reads the text (and validates
    the controller) from another file than the one named in errors (a file being
    written). Raises :class:`StoreError`.
    """
    p = Path(path)
    rd = _Reader(p, fix)
    src = validate_from or p
    text, raw = rd.text(src)
    model = rd.table(raw, "model", "")
    if model.get("schema") != SCHEMA:
        raise rd.fail("model.schema", f"{model.get('schema')!r} is not {SCHEMA!r}")
    saved = rd.get(model, "saved_utc", str, "model")
    try:
        datetime.fromisoformat(saved)
    except ValueError:
        raise rd.fail("model.saved_utc", f"{saved!r} is not an ISO 8601 date") from None
    identity = rd.identity(model)
    key = rd.get(model, "key", str, "model")
    if key != identity.key:
        raise rd.fail("model.key", f"{key!r} is not the key of the vehicle stored with it ({identity.key!r})")
    return StoredModel(key, p, identity, saved, rd.axes(model), rd.link(model), rd.fingerprint(model),
                       rd.controller(raw, src), text)


# ---------------------------------------------------------------------------------------
# The store
# ---------------------------------------------------------------------------------------


def default_root() -> Path:
    """``$HEXDOB_MODEL_STORE``, else ``models/`` in the user's data directory."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser()
    import platformdirs  # only where the store is used without a folder of its own

    return Path(platformdirs.user_data_dir("hexdob-gcs")) / "models"


def _snippet_of(result_or_snippet: Mapping[str, Any] | str, where: Path) -> tuple[str, tuple[AxisSummary, ...]]:
    """The snippet text and the axis summaries of an identify result or a snippet's text."""
    fix = "store the result of a fit that passed its checks (`hexdob-gcs identify --write` writes one)"
    if isinstance(result_or_snippet, str):
        try:
            raw = tomllib.loads(result_or_snippet)
            res = result_from_snippet_text(result_or_snippet, str(where))
        except (tomllib.TOMLDecodeError, LogError) as exc:
            raise StoreError(where, "", f"not an identify snippet ({exc})", fix) from None
        if "model" in raw:
            raise StoreError(where, "model", "the text is a stored model already",
                             "use ModelStore.import_ (`hexdob-gcs models import FILE`)")
        return result_or_snippet.rstrip("\n") + "\n", _axes_of_result(res)
    result = result_or_snippet
    if not result.get("recommendation") or not isinstance(result.get("axes"), Mapping):
        raise StoreError(where, "recommendation", "the identify result has no recommendation (no axis fitted)",
                         fix)
    return snippet_text(dict(result)), _axes_of_result(result)


class ModelStore:
    """The folder of stored models, one ``<key>.toml`` per vehicle.

    Parameters
    ----------
    root
        The folder; None: :func:`default_root` (``$HEXDOB_MODEL_STORE`` or the user's
        data directory). Created on the first save.
    """

    def __init__(self, root: str | Path | None = None) -> None:
        self.root = Path(root) if root is not None else default_root()

    def path_of(self, key: str) -> Path:
        """The file a key is stored in."""
        return self.root / f"{sanitise_key(key)}.toml"

    def fix_for(self, key: str) -> str:
        return (f"remove it (`hexdob-gcs models forget {key}`) and identify the vehicle again, "
                "or correct the field")

    def keys(self) -> list[str]:
        """The keys there are a file for, sorted."""
        if not self.root.is_dir():
            return []
        return sorted(p.stem for p in self.root.glob("*.toml") if not p.name.startswith("."))

    def save(self, identity: VehicleIdentity, result_or_snippet: Mapping[str, Any] | str,
             fingerprint: ParamFingerprint, link_info: LinkInfo, *, saved_utc: str | None = None) -> Path:
        """Store a model for ``identity`` (replacing the one there was); its path.

        ``result_or_snippet``: the identify result (``identify --json``'s object, or
        in-flight identification's, with its recommendation) or a snippet's text.
        The file is checked by the same reader as :meth:`load` before it replaces the
        old one, so a model out of the controller config's ranges is refused with a
        :class:`StoreError` and never stored.
        """
        path = self.path_of(identity.key)
        snippet, axes = _snippet_of(result_or_snippet, path)
        text = snippet + model_table_text(identity.key, identity, axes, fingerprint, link_info,
                                          saved_utc or _now_utc())
        return self._write_checked(path, text, "the fit's model is refused by the controller config: not stored")

    def _write_checked(self, path: Path, text: str, fix: str) -> Path:
        """Write ``text`` to ``path`` through a temporary file checked by :func:`read_model_file`."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            tmp = self.root / f".{path.name}.{os.getpid()}.tmp"
            tmp.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise StoreError(path, "", f"cannot write the store ({exc})",
                             f"check the folder, or set {ENV_VAR} to another") from None
        try:
            read_model_file(path, fix, validate_from=tmp)
            os.replace(tmp, path)
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink()
        return path

    def load(self, identity: VehicleIdentity) -> StoredModel | None:
        """The model stored for ``identity``; None when there is none.

        Raises :class:`StoreError` (naming the file, the field and the fix) for a file
        that cannot be used, or one that holds another vehicle.
        """
        path = self.path_of(identity.key)
        if not path.is_file():
            return None
        stored = read_model_file(path, self.fix_for(identity.key))
        if stored.key != identity.key:  # pragma: no cover - read_model_file checks key vs identity
            raise StoreError(path, "model.key", f"holds {stored.key!r}, not {identity.key!r}",
                             self.fix_for(identity.key))
        return stored

    def get(self, key: str) -> StoredModel:
        """The model stored under ``key``: :class:`UnknownModel` when there is none,
        :class:`StoreError` when its file cannot be used."""
        path = self.path_of(key)
        if not path.is_file():
            raise UnknownModel(self.root, key, self.keys())
        stored = read_model_file(path, self.fix_for(key))
        if stored.key != path.stem:
            raise StoreError(path, "model.key", f"{stored.key!r} does not match the file's name",
                             self.fix_for(path.stem))
        return stored

    def check(self, stored: StoredModel, fingerprint: ParamFingerprint | str) -> tuple[bool, str]:
        """:func:`check_fingerprint`: may ``stored`` fly on a vehicle with this fingerprint?"""
        return check_fingerprint(stored, fingerprint)

    def list(self) -> list[StoredModel]:
        """Every stored model, by key; a file that cannot be used is an entry whose
        ``error`` says why (the listing goes on)."""
        out = []
        for key in self.keys():
            try:
                out.append(self.get(key))
            except StoreError as exc:
                out.append(StoredModel(key, self.path_of(key), error=str(exc)))
        return out

    def forget(self, key: str) -> Path:
        """Delete the model stored under ``key`` (even a corrupt one); its former path.
        :class:`UnknownModel` when there is none."""
        path = self.path_of(key)
        if not path.is_file():
            raise UnknownModel(self.root, key, self.keys())
        path.unlink()
        return path

    def export(self, key: str, path: str | Path) -> Path:
        """Copy the (checked) model stored under ``key`` to ``path``; ``path``."""
        stored = self.get(key)
        out = Path(path)
        try:
            out.write_text(stored.text, encoding="utf-8")
        except OSError as exc:
            raise StoreError(out, "", f"cannot write it ({exc})", "choose another file") from None
        return out

    def import_(self, path: str | Path) -> StoredModel:
        """Check a file written by :meth:`export` and store it under its vehicle's key
        (replacing the one there was); the stored model. Raises :class:`StoreError`
        naming ``path`` and the field when it cannot be used."""
        src = Path(path)
        fix = "import a file written by `hexdob-gcs models export` (or fix the field)"
        stored = read_model_file(src, fix)
        dest = self._write_checked(self.path_of(stored.key), stored.text, fix)
        return read_model_file(dest, self.fix_for(stored.key))
