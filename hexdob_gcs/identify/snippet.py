"""The model snippet: the identify result as TOML for ``--controller-config``, and back.

:func:`snippet_text` writes ``[controller]`` keys (nominal model, ``model_delay_s``,
``delay_s`` = the delay uncertainty the DOB does not model, ``q_tau_s``, ``hinf_margin``)
with comments saying where they came from, then an ``[identify]`` table with the fit and
its confidence region (ignored by the controller). :func:`result_from_snippet` rebuilds the
parts of the identify result that ``analyze`` needs from such a file;
:func:`read_identified` reads either form (the JSON of ``identify --json`` or a snippet).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

from hexdob_gcs.control.stability import DEFAULT_MARGIN
from hexdob_gcs.identify.logs import LogError
from hexdob_gcs.identify.result import AXES, SCHEMA, finite_band, frf_of


def toml_value(v: Any) -> str:
    """One TOML value (string, bool, float, int or a list of them); NaN as ``nan``."""
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(float(v)) if math.isfinite(v) else "nan"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def _param_text(name: str, m: dict[str, Any], iv: dict[str, Any]) -> str:
    """``name = value [low, high]`` of a model entry's parameter (4 significant digits)."""
    v = m["params"].get(name, m.get(name))
    txt = f"{name} = {v:.4g}"
    if name in iv:
        txt += f" [{iv[name]['low']:.4g}, {iv[name]['high']:.4g}]"
    return txt


def _fit_comments(res: dict[str, Any]) -> list[str]:
    """The comment lines on top: the logs, the options, each axis's fit and why it won."""
    lines = [
        "# Inner-loop model identified by `hexdob-gcs identify` from:",
        *[f"#   {lg['path']} ({lg['format']}; command: {lg['command_source']})" for lg in res["logs"]],
        f"# seed {res['seed']}, {res['draws']} bootstrap draws, {100 * res['level']:g} % intervals, "
        f"margin {res['margin']:g}, loop rate {res['loop_rate_hz']:g} Hz.",
    ]
    for ax, a in res["axes"].items():
        if a["status"] != "ok":
            lines.append(f"# {ax}: refused: {a['reason']}")
            continue
        m = a["model"]
        iv = a.get("intervals") or {}
        parts = [_param_text(k, m, iv) for k in ("delay_s", "gain", *m["params"])]
        val = a["selection"]["candidates"][m["kind"]]["validation"]
        lines.append(f"# {ax}: {m['kind']}: " + ", ".join(parts)
                     + f"; held-out NRMSE {val['nrmse']:.3f} (VAF {val['vaf_pct']:.1f} %)")
        lines.append(f"#   chosen because: {a['selection']['reason']}")
    return lines


def _controller_section(res: dict[str, Any]) -> list[str]:
    """The comments on the recommendation and the ``[controller]`` table."""
    rec = res["recommendation"]
    lines = [
        f"# Nominal model from the {rec['axis']} axis; tau keeps ||Delta*Q||inf <= {res['margin']:g} "
        "over every axis's confidence region and measured FRF.",
        f"# delay_s = the delay the DOB does not model: interval half-width + one control period + "
        f"{rec.get('delay_variation', 0.0):g} x the fitted delay (its variation in flight, --delay-variation).",
        f"# Thesis form instead (DOB models no delay): model_delay_s = 0.0, delay_s = "
        f"{rec['thesis_form']['delay_s']}, q_tau_s = {rec['thesis_form']['q_tau_s']}.",
        *[f"# note: {n}" for n in rec["notes"]],
        "",
        "[controller]",
    ]
    lines += [f"{k} = {toml_value(v)}" for k, v in rec["controller"].items()]
    # the margin q_tau_s was chosen for: later recommendations from this config keep it
    lines.append(f"hinf_margin = {toml_value(float(res['margin']))}")
    return lines


def _axis_table(ax: str, a: dict[str, Any]) -> list[str]:
    """``[identify.<axis>]``: the model, its bootstrap draws and the FRF on the coherent band."""
    m = a["model"]
    lines = ["", f"[identify.{ax}]", f"kind = {toml_value(m['kind'])}",
             f"delay_s = {toml_value(float(m['delay_s']))}", f"gain = {toml_value(float(m['gain']))}"]
    lines += [f"{k} = {toml_value(float(v))}" for k, v in m["params"].items()]
    if m.get("pid"):
        lines += [f"pid_{k} = {toml_value(float(v))}" for k, v in m["pid"].items()]
    b = a.get("bootstrap")
    if b:
        dm = b["draws_models"]
        lines.append(f"draws_delay_s = {toml_value([float(d['delay_s']) for d in dm])}")
        lines.append(f"draws_gain = {toml_value([float(d['gain']) for d in dm])}")
        for k in m["params"]:
            lines.append(f"draws_{k} = {toml_value([float(d['params'][k]) for d in dm])}")
    w, h, band, coh = frf_of(a)
    if finite_band(band):
        sel = (w >= band[0]) & (w <= band[1])
        lines.append(f"frf_omega_rad_s = {toml_value(w[sel].tolist())}")
        lines.append(f"frf_re = {toml_value(h[sel].real.tolist())}")
        lines.append(f"frf_im = {toml_value(h[sel].imag.tolist())}")
        if coh is not None:
            lines.append(f"frf_coherence = {toml_value(coh[sel].tolist())}")
        lines.append(f"frf_band_rad_s = {toml_value(list(band))}")
    return lines


def snippet_text(res: dict[str, Any]) -> str:
    """The ``--write`` TOML: ``[controller]`` keys with comments, then ``[identify]`` data.

    ``res`` is an identify result with a ``recommendation``
    (:func:`hexdob_gcs.identify.pipeline.identify_logs`, or in-flight identification's).
    """
    lines = _fit_comments(res) + _controller_section(res)
    lines += ["", "# The fit and its confidence region, for `hexdob-gcs analyze --model` (the controller "
              "ignores this table).", "[identify]", f"schema = {toml_value(SCHEMA)}",
              f"margin = {toml_value(float(res['margin']))}",
              f"loop_rate_hz = {toml_value(float(res['loop_rate_hz']))}",
              f"nominal_axis = {toml_value(res['recommendation']['axis'])}"]
    # the settings the recommendation was made with: analyze --model recomputes the same tau
    for key in ("q_a0", "q_a1", "delay_variation", "seed", "draws"):
        if isinstance(res.get(key), int | float):
            lines.append(f"{key} = {toml_value(res[key])}")
    if res.get("outer"):
        lines.append(f"outer = {toml_value([float(v) for v in res['outer']])}")
    for ax, a in res["axes"].items():
        if a["status"] == "ok":
            lines += _axis_table(ax, a)
    return "\n".join(lines) + "\n"


def _axis_from_table(t: dict[str, Any]) -> dict[str, Any]:
    """One axis entry of the identify result from its ``[identify.<axis>]`` table."""
    reserved = {"kind", "delay_s", "gain"}
    params = {k: float(v) for k, v in t.items() if k not in reserved and not k.startswith(("draws_", "frf_", "pid_"))}
    pid = {k[4:]: float(v) for k, v in t.items() if k.startswith("pid_")} or None
    model = {"kind": t["kind"], "delay_s": float(t["delay_s"]), "gain": float(t["gain"]), "params": params}
    if pid:
        model["pid"] = pid
    draws = []
    if "draws_delay_s" in t:
        for i in range(len(t["draws_delay_s"])):
            draws.append({"delay_s": t["draws_delay_s"][i], "gain": t["draws_gain"][i],
                          "params": {k: t[f"draws_{k}"][i] for k in params}})
    frf = {"omega_rad_s": t.get("frf_omega_rad_s", []), "re": t.get("frf_re", []),
           "im": t.get("frf_im", []), "band_rad_s": t.get("frf_band_rad_s", [None, None]),
           "coherence": t.get("frf_coherence")}
    return {"status": "ok", "model": model, "bootstrap": {"draws_models": draws} if draws else None,
            "frf": frf, "intervals": None}


def result_from_snippet(path: str) -> dict[str, Any]:
    """Rebuild the parts of the identify JSON that ``analyze`` needs from a ``--write`` snippet.

    Raises :class:`~hexdob_gcs.identify.logs.LogError` for a file that cannot be read or
    is not a snippet.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise LogError(path, f"cannot read the model snippet: {exc}") from None
    return result_from_snippet_text(text, path)


def result_from_snippet_text(text: str, path: str) -> dict[str, Any]:
    """:func:`result_from_snippet` of a snippet's text; ``path`` names it in errors.

    Raises :class:`~hexdob_gcs.identify.logs.LogError` for text that is not TOML or not
    a snippet.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise LogError(path, f"cannot read the model snippet: {exc}") from None
    ident = raw.get("identify")
    if not isinstance(ident, dict) or ident.get("schema") != SCHEMA:
        raise LogError(path, "not an identify snippet (no [identify] table with schema "
                       f"{SCHEMA!r}); pass the file written by `hexdob-gcs identify --write`")
    axes = {ax: _axis_from_table(ident[ax]) for ax in AXES if isinstance(ident.get(ax), dict)}
    if not axes:
        raise LogError(path, "the [identify] table holds no fitted axis")
    out = {"schema": SCHEMA, "axes": axes, "margin": float(ident.get("margin", DEFAULT_MARGIN)),
           "loop_rate_hz": float(ident.get("loop_rate_hz", 100.0)), "logs": [{"path": path}],
           "controller": raw.get("controller", {})}
    for key in ("q_a0", "q_a1", "delay_variation", "seed", "draws", "outer"):
        if key in ident:
            out[key] = ident[key]
    return out


def read_identified(path: str) -> dict[str, Any]:
    """An identify result from a file: the JSON of ``identify --json`` or a ``--write`` snippet.

    Raises :class:`~hexdob_gcs.identify.logs.LogError` (naming the file) for a file that
    cannot be read, invalid JSON, JSON of another schema, or a bad snippet.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise LogError(path, str(exc.strerror or exc)) from None
    if not text.lstrip().startswith("{"):
        return result_from_snippet(path)
    try:
        res = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LogError(path, f"not valid JSON ({exc})") from None
    if not isinstance(res, dict) or res.get("schema") != SCHEMA:
        raise LogError(path, "not the JSON of `hexdob-gcs identify --json` (schema hexdob-identify/1)")
    return res
