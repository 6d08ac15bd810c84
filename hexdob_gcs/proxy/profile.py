"""Link-fault profiles: TOML files (``configs/link-faults/``) into frozen, validated dataclasses.

A profile says which faults the proxy injects in each direction. *Uplink* is ground
station → vehicle, *downlink* vehicle → ground station. Layout::

    description = "30 % independent loss and 50 ms ± 20 ms jitter, both ways"
    clock = "proxy"            # blackout times on the proxy's clock (default) or "vehicle"

    [both]                     # applies to uplink and downlink ...
    loss = 0.30
    delay_s = 0.050
    jitter_s = 0.020

    [downlink]                 # ... and a key here overrides the same key of [both]
    duplicate = 0.01

A *radio* (limited bandwidth and a buffer) is described by the same tables: ``rate_bps``
(the air link's bit rate), ``queue_bytes`` (the radio's buffer, drop-tail when full),
``frame_overhead_bytes`` (air framing added to each MAVLink frame) and ``air_latency_s``;
and by the optional ``[radio]`` table of what both directions share::

    [radio]
    half_duplex = true         # one air channel, the directions take turns (SiK's TDM)
    turnaround_s = 0.004       # lost each time the channel changes direction
    window_s = 0.113           # a direction keeps the channel this long while the other waits

A delay step (``[[downlink.steps]]`` with ``at_s`` and ``delay_s``) replaces ``delay_s``
from its time on, on the clock of the blackouts.

Every key of a direction table is listed in :data:`FAULT_KEYS` (with its range and
meaning, used by ``hexdob-gcs proxy --help``). Unknown keys, wrong types and values out
of range are refused with the key path (``downlink.loss: 1.5 is out of range …``).

Blackout times (``blackouts = [[start_s, duration_s], …]``) count from the proxy's start
with ``clock = "proxy"``, or on the vehicle's clock with ``clock = "vehicle"``: seconds of
the vehicle's ``time_boot_ms`` since the first one the proxy forwarded (so they mean the
same for a vehicle that booted an hour ago and for a SITL started a second ago, and
follow a lockstep or sped-up SITL's simulated time).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hexdob_gcs.schema import ConfigError, from_dict, spec

PROFILE_DIR = Path(__file__).resolve().parents[2] / "configs" / "link-faults"
DIRECTIONS = ("uplink", "downlink")
CLOCKS = ("proxy", "vehicle")
JITTER_DISTS = ("uniform", "normal")


@dataclass(frozen=True, slots=True)
class DelayStep:
    """From ``at_s`` on (the profile's clock), the direction's fixed delay is ``delay_s``."""

    at_s: float = field(metadata=spec(0.0, 1e9, "when the step takes effect (s, clock of the blackouts)"))
    delay_s: float = field(metadata=spec(0.0, 60.0, "the fixed delay from then on (s)"))


@dataclass(frozen=True, slots=True)
class RadioLink:
    """What both directions of a radio share (the ``[radio]`` table)."""

    half_duplex: bool = field(default=False, metadata=spec(
        doc="true: one air channel for both directions, which take turns (time division, as SiK radios); "
        "needs rate_bps in both directions"))
    turnaround_s: float = field(default=0.0, metadata=spec(
        0.0, 10.0, "half duplex: time lost each time the channel changes direction (s)"))
    window_s: float = field(default=0.0, metadata=spec(
        0.0, 10.0, "half duplex: how long a direction keeps the channel while the other has frames waiting "
        "(its TDM window, s); 0 = the earliest frame goes first"))


@dataclass(frozen=True, slots=True)
class DirectionFaults:
    """The faults of one direction. All probabilities are per MAVLink frame."""

    loss: float = field(default=0.0, metadata=spec(0.0, 1.0, "independent (Bernoulli) loss probability"))
    burst_p_good_bad: float = field(default=0.0, metadata=spec(
        0.0, 1.0, "Gilbert-Elliott: probability of going from the good to the bad state, per frame"))
    burst_p_bad_good: float = field(default=1.0, metadata=spec(
        0.0, 1.0, "Gilbert-Elliott: probability of going from the bad to the good state, per frame "
        "(mean burst = 1/p frames)"))
    burst_loss_good: float = field(default=0.0, metadata=spec(0.0, 1.0, "Gilbert-Elliott: loss probability in the good state"))
    burst_loss_bad: float = field(default=1.0, metadata=spec(0.0, 1.0, "Gilbert-Elliott: loss probability in the bad state"))
    delay_s: float = field(default=0.0, metadata=spec(0.0, 60.0, "fixed delay added to every frame (s)"))
    jitter_s: float = field(default=0.0, metadata=spec(
        0.0, 60.0, "jitter (s): half-width of the uniform spread, or the normal's standard deviation; "
        "the total delay is clipped at 0"))
    jitter_dist: str = field(default="uniform", metadata=spec(doc="jitter distribution", choices=JITTER_DISTS))
    preserve_order: bool = field(default=True, metadata=spec(
        doc="true: a frame never overtakes an earlier one (a FIFO link; jitter queues); "
        "false: jittered frames may overtake each other, as netem does"))
    duplicate: float = field(default=0.0, metadata=spec(0.0, 1.0, "probability that a frame is sent twice"))
    duplicate_delay_s: float = field(default=0.0, metadata=spec(0.0, 60.0, "the copy follows the original after this long (s)"))
    reorder: float = field(default=0.0, metadata=spec(0.0, 1.0, "probability that a frame is held back so later ones overtake it"))
    reorder_hold_s: float = field(default=0.02, metadata=spec(0.0, 60.0, "how long a held-back frame waits (s)"))
    corrupt: float = field(default=0.0, metadata=spec(
        0.0, 1.0, "probability that a frame gets corrupt_bits bit flips in its payload/CRC (the receiver's CRC rejects it)"))
    corrupt_bits: int = field(default=1, metadata=spec(1, 64, "bits flipped in a corrupted frame"))
    corrupt_byte_rate: float = field(default=0.0, metadata=spec(
        0.0, 1.0, "per-byte probability of a bit flip in the payload/CRC (in addition to corrupt)"))
    blackouts: tuple[tuple[float, float], ...] = field(default=(), metadata=spec(
        0.0, 1e9, "[[start_s, duration_s], ...]: windows in which every frame is dropped"))
    rate_bps: float = field(default=0.0, metadata=spec(
        0.0, 1e10, "air bit rate (bit/s) of a radio: a frame takes (bytes + frame_overhead_bytes)*8/rate_bps "
        "on the air and frames queue behind each other; 0 = unlimited"))
    queue_bytes: int = field(default=0, metadata=spec(
        0, 1 << 30, "the radio's buffer (bytes of MAVLink frames waiting or on the air); a frame that does not "
        "fit is dropped (drop-tail, reason queue); 0 = unlimited; needs rate_bps"))
    frame_overhead_bytes: int = field(default=0, metadata=spec(
        0, 4096, "air framing bytes added to each frame (preamble, sync, header, CRC, ECC)"))
    air_latency_s: float = field(default=0.0, metadata=spec(
        0.0, 60.0, "fixed latency of the radio after a frame's last bit is on the air (s)"))
    steps: tuple[DelayStep, ...] = field(default=(), metadata=spec(
        doc="[[TABLE.steps]] at_s = ..., delay_s = ...: from at_s on (clock of the blackouts) delay_s is this"))

    def __post_init__(self) -> None:
        for i, (start_s, dur_s) in enumerate(self.blackouts):
            if not (math.isfinite(start_s) and math.isfinite(dur_s)) or dur_s <= 0.0:
                raise ConfigError(f"blackouts[{i}]", f"[{start_s}, {dur_s}]: duration_s must be > 0")
        for i in range(1, len(self.steps)):
            if self.steps[i].at_s <= self.steps[i - 1].at_s:
                raise ConfigError(f"steps[{i}].at_s", f"{self.steps[i].at_s}: steps must be in increasing at_s")

    @property
    def radio(self) -> bool:
        """Whether frames go through a rate-limited air channel."""
        return self.rate_bps > 0.0

    def delay_at(self, now_s: float | None) -> float:
        """The fixed delay at profile time ``now_s`` (None: before the clock started)."""
        delay_s = self.delay_s
        if now_s is None:
            return delay_s
        for step in self.steps:
            if step.at_s > now_s:
                break
            delay_s = step.delay_s
        return delay_s

    @property
    def active(self) -> bool:
        """Whether this direction injects anything at all."""
        return self != DirectionFaults()


#: key -> (default, doc) of a direction table, for the CLI's help.
FAULT_KEYS: dict[str, tuple[Any, str]] = {
    f.name: (f.default, f.metadata.get("doc", "")) for f in dataclasses.fields(DirectionFaults)
}
#: key -> (default, doc) of the ``[radio]`` table.
RADIO_KEYS: dict[str, tuple[Any, str]] = {
    f.name: (f.default, f.metadata.get("doc", "")) for f in dataclasses.fields(RadioLink)
}


@dataclass(frozen=True, slots=True)
class FaultProfile:
    """A named set of faults for both directions.

    ``clock`` is the clock of the blackout windows: ``"proxy"`` (seconds since the proxy
    started; the default) or ``"vehicle"`` (seconds of the forwarded ``time_boot_ms``
    since the first one seen).
    """

    name: str = "clean"
    description: str = ""
    clock: str = "proxy"
    uplink: DirectionFaults = DirectionFaults()
    downlink: DirectionFaults = DirectionFaults()
    radio: RadioLink = RadioLink()

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ConfigError("clock", f"{self.clock!r} is not one of {', '.join(CLOCKS)}")
        for d in DIRECTIONS:
            faults = self.direction(d)
            if faults.queue_bytes > 0 and not faults.radio:
                raise ConfigError(f"{d}.queue_bytes", f"{faults.queue_bytes}: a queue fills only behind a rate "
                                  "limit; set rate_bps > 0 too (or queue_bytes = 0)")
        if self.radio.half_duplex and not (self.uplink.radio and self.downlink.radio):
            raise ConfigError("radio.half_duplex", "a shared air channel needs rate_bps > 0 in both directions "
                              "(set both.rate_bps)")

    def direction(self, name: str) -> DirectionFaults:
        if name == "uplink":
            return self.uplink
        if name == "downlink":
            return self.downlink
        raise ValueError(f"direction {name!r} is not uplink or downlink")

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON-ready)."""

        def fix(v: Any) -> Any:
            if isinstance(v, tuple):
                return [fix(x) for x in v]
            return v

        return {
            "name": self.name,
            "description": self.description,
            "clock": self.clock,
            "radio": dataclasses.asdict(self.radio),
            **{d: {k: fix(v) for k, v in dataclasses.asdict(self.direction(d)).items()} for d in DIRECTIONS},
        }


@dataclass(frozen=True)
class _ProfileFile:
    description: str = ""
    clock: str = field(default="proxy", metadata=spec(doc="clock of the blackout windows", choices=CLOCKS))
    radio: dict[str, Any] = field(default_factory=dict)
    both: dict[str, Any] = field(default_factory=dict)
    uplink: dict[str, Any] = field(default_factory=dict)
    downlink: dict[str, Any] = field(default_factory=dict)


def profile_from_dict(data: Mapping[str, Any], name: str = "custom") -> FaultProfile:
    """Build a profile from a mapping laid out as the TOML file (see the module docstring).

    Raises
    ------
    ConfigError
        Naming the key path (``both.loss``, ``downlink.blackouts[0]``) and what is allowed.
    """
    top = from_dict(_ProfileFile, data)
    # Validate each table on its own, so an error names the table the key was written in.
    for table in ("both", "uplink", "downlink"):
        from_dict(DirectionFaults, getattr(top, table), table)
    dirs = {d: from_dict(DirectionFaults, {**top.both, **getattr(top, d)}, d) for d in DIRECTIONS}
    radio = from_dict(RadioLink, top.radio, "radio")
    return FaultProfile(name=name, description=top.description, clock=top.clock,
                        uplink=dirs["uplink"], downlink=dirs["downlink"], radio=radio)


def builtin_profiles() -> list[str]:
    """Names of the profiles in ``configs/link-faults/``."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def _set_key(raw: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    if len(parts) == 1:
        raw[parts[0]] = value
        return
    if len(parts) != 2 or parts[0] not in ("both", "uplink", "downlink", "radio"):
        raise ConfigError(dotted, "expected KEY (description, clock) or TABLE.KEY with TABLE one of "
                          "both, uplink, downlink, radio (e.g. both.loss=0.1, radio.half_duplex=true)")
    table = raw.setdefault(parts[0], {})
    if not isinstance(table, dict):
        raise ConfigError(parts[0], "expected a table")
    table[parts[1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``"both.loss=0.1"`` → ``("both.loss", 0.1)``; the value is read as TOML, else a string."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError("--set", f"{text!r}: expected KEY=VALUE, e.g. both.loss=0.1 or downlink.blackouts=[[5,2]]")
    try:
        parsed: Any = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key, parsed


def load_profile(profile: str | Path | FaultProfile | Mapping[str, Any],
                 overrides: Mapping[str, Any] | None = None, override_source: str = "override") -> FaultProfile:
    """A profile from a built-in name, a TOML file, a mapping or a profile, plus overrides.

    Parameters
    ----------
    profile
        A name in ``configs/link-faults/`` (``clean``, ``loss30``, …), a path to a TOML
        file, a mapping laid out as the file, or a :class:`FaultProfile` (returned as is
        when there are no overrides).
    overrides
        ``{"both.loss": 0.1, "clock": "vehicle"}``: keys set on top of the file's.
    override_source
        What an error in an override is attributed to (the CLI says ``--set``).

    Raises
    ------
    ConfigError
        Unknown name, unreadable file, or a bad key (with its path and the file).
    """
    if isinstance(profile, FaultProfile) and not overrides:
        return profile
    source: str | None = None
    if isinstance(profile, FaultProfile):
        raw: dict[str, Any] = {"description": profile.description, "clock": profile.clock,
                               "radio": dataclasses.asdict(profile.radio),
                               "uplink": _direction_raw(profile.uplink),
                               "downlink": _direction_raw(profile.downlink)}
        name = profile.name
    elif isinstance(profile, Mapping):
        raw = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in profile.items()}
        name = "custom"
    else:
        path = Path(profile)
        text = str(profile)
        if not (text.endswith(".toml") or path.is_file() or "/" in text):
            path = PROFILE_DIR / f"{text}.toml"
            if not path.is_file():
                raise ConfigError("profile", f"{text!r} is not a built-in profile ({', '.join(builtin_profiles())}) "
                                  "nor a TOML file")
        source = str(path)
        try:
            raw = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError("", f"no such file {str(path)!r}", source) from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("", f"not valid TOML: {exc}", source) from None
        name = path.stem
    try:
        base = profile_from_dict(raw, name=name)
    except ConfigError as exc:
        if source is None:
            raise
        raise ConfigError(exc.key_path, str(exc).split(": ", 1)[-1], source) from None
    if not overrides:
        return base
    for key, value in overrides.items():
        _set_key(raw, key, value)
    try:
        return profile_from_dict(raw, name=name)
    except ConfigError as exc:
        raise ConfigError(exc.key_path, str(exc).split(": ", 1)[-1], override_source) from None


def _direction_raw(d: DirectionFaults) -> dict[str, Any]:
    raw = dataclasses.asdict(d)  # steps become tables
    raw["blackouts"] = [list(w) for w in d.blackouts]
    return raw
