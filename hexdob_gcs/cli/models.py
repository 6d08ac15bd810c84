"""``hexdob-gcs models``: the per-vehicle model store (list, show, forget, export, import).

::

    hexdob-gcs models list                      # key, vehicle, date, model per axis, tau, fingerprint
    hexdob-gcs models show px4-uid-f835fa93bd8a9e5f
    hexdob-gcs models export px4-uid-f835fa93bd8a9e5f model.toml
    hexdob-gcs models import model.toml         # checked first: a bad file is refused
    hexdob-gcs models forget px4-uid-f835fa93bd8a9e5f

The store is one TOML file per vehicle in ``$HEXDOB_MODEL_STORE`` or the user's data
directory (:mod:`hexdob_gcs.identify.store`); each file is the ``identify --write``
snippet plus a ``[model]`` table, so an exported file is also a ``--controller-config``.
This module only parses and prints.

Exit status (:class:`~hexdob_gcs.cli.exits.ExitCode`): 0 done; 1 ``list`` found files it
could not use (each is listed with why); 2 an unknown key (the known ones are listed), a
file that cannot be used (naming the file and the field) or one that cannot be written.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

from hexdob_gcs.cli import options as opt
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.identify.result import AXES
from hexdob_gcs.identify.store import ModelStore, StoredModel, StoreError
from hexdob_gcs.jsonutil import json_clean


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``hexdob-gcs models``."""
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    ls = sub.add_parser("list", help="the stored models, one line each")
    opt.add_json(ls, what="the stored models")
    show = sub.add_parser("show", help="one stored model: its metadata and its TOML")
    show.add_argument("key", metavar="KEY", help="its key (see `models list`)")
    opt.add_json(show, what="the model")
    forget = sub.add_parser("forget", help="delete a stored model (the next flight identifies again)")
    forget.add_argument("key", metavar="KEY")
    export = sub.add_parser("export", help="copy a stored model to a file (also a --controller-config)")
    export.add_argument("key", metavar="KEY")
    export.add_argument("file", metavar="FILE")
    imp = sub.add_parser("import", help="check a file written by `models export` and store it")
    imp.add_argument("file", metavar="FILE")


def _num(v: float, fmt: str) -> str:
    return fmt.format(v) if math.isfinite(v) else "-"


def _row(m: StoredModel) -> list[str]:
    if not m.ok:
        return [m.key, f"ERROR: {m.error}"]
    axes = [a.text() if a is not None else "-" for a in (m.axis(ax) for ax in AXES)]
    ident = m.identity
    return [m.key, ident.label if ident is not None else "-", m.saved_utc, *axes,
            _num(m.q_tau_s, "{:.3f} s"), str(m.fingerprint)]


def table_text(models: Sequence[StoredModel]) -> str:
    """The ``list`` table: key, vehicle, date, model per axis, τ, fingerprint."""
    head = ["KEY", "VEHICLE", "SAVED (UTC)", *[ax.upper() for ax in AXES], "TAU", "FINGERPRINT"]
    rows = [_row(m) for m in models]
    full = [r for r in rows if len(r) == len(head)]
    widths = [max(len(r[i]) for r in [head, *full]) for i in range(len(head))]
    lines = []
    for r in [head, *rows]:
        if len(r) != len(head):  # a file that could not be read: its key and why
            lines.append(f"{r[0]:<{widths[0]}}  {r[1]}")
            continue
        lines.append("  ".join(f"{c:<{w}}" for c, w in zip(r, widths, strict=True)).rstrip())
    return "\n".join(lines)


def show_text(m: StoredModel) -> str:
    """``show``: the metadata in words, then the file."""
    ident = m.identity
    lines = [f"key:         {m.key}", f"file:        {m.path}",
             f"vehicle:     {ident.label if ident is not None else '-'}",
             f"saved (UTC): {m.saved_utc}",
             f"link:        {m.link.scheme or '-'} ({m.link.backend or '-'}), loop {_num(m.link.loop_rate_hz, '{:g}')} Hz"]
    for a in m.axes:
        quality = (f"; held-out NRMSE {a.nrmse:.3f}, VAF {a.vaf_pct:.1f} %" if math.isfinite(a.nrmse) else "")
        lines.append(f"{a.axis + ':':<13}{a.text()}" + (f" ({a.reason})" if a.reason else "") + quality)
    lines.append(f"tau:         {_num(m.q_tau_s, '{:.3f} s')}")
    fp = m.fingerprint
    lines.append(f"fingerprint: {fp}" + (f" of {len(fp.params)} parameters: " + ", ".join(
        f"{n}={v:g}" for n, v in fp.params) if fp.params else " (no attitude-loop parameter was read)"))
    return "\n".join(lines) + f"\n\n--- {m.path} ---\n" + m.text.rstrip("\n")


def _list(store: ModelStore, args: argparse.Namespace) -> ExitCode:
    models = store.list()
    bad = [m for m in models if not m.ok]
    if args.json:
        print(json.dumps(json_clean({"store": str(store.root), "models": [m.as_dict() for m in models]}),
                         allow_nan=False))
    elif not models:
        print(f"no stored models in {store.root}")
    else:
        print(f"model store {store.root}: {len(models)} model(s)\n" + table_text(models))
    for m in bad:
        print(f"hexdob-gcs models list: {m.error}", file=sys.stderr)
    return ExitCode.INCOMPLETE if bad else ExitCode.OK


def _show(store: ModelStore, args: argparse.Namespace) -> ExitCode:
    m = store.get(args.key)
    if args.json:
        print(json.dumps(json_clean({**m.as_dict(), "text": m.text}), allow_nan=False))
    else:
        print(show_text(m))
    return ExitCode.OK


def _forget(store: ModelStore, args: argparse.Namespace) -> ExitCode:
    path = store.forget(args.key)
    print(f"forgot {args.key} ({path}): the next flight on that vehicle identifies it again")
    return ExitCode.OK


def _export(store: ModelStore, args: argparse.Namespace) -> ExitCode:
    out = store.export(args.key, args.file)
    print(f"exported {args.key} to {out}")
    return ExitCode.OK


def _import(store: ModelStore, args: argparse.Namespace) -> ExitCode:
    m = store.import_(args.file)
    label = m.identity.label if m.identity is not None else m.key
    print(f"imported {args.file} as {m.key} ({label}) into {store.root}")
    return ExitCode.OK


ACTIONS = {"list": _list, "show": _show, "forget": _forget, "export": _export, "import": _import}


def run(args: argparse.Namespace) -> ExitCode:
    """Entry point of ``hexdob-gcs models``."""
    store = ModelStore()
    try:
        return ACTIONS[args.action](store, args)
    except StoreError as exc:
        print(f"hexdob-gcs models {args.action}: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
