"""``fast_init``: the faster ``__init__`` of the per-period frozen dataclasses is the same
constructor (signature, defaults, equality, frozenness, ``dataclasses.replace``)."""

from __future__ import annotations

import dataclasses

import pytest

from hexdob_gcs.types import ControlDiagnostics, Setpoint, VehicleState, fast_init


def test_fast_init_builds_the_same_frozen_objects() -> None:
    @dataclasses.dataclass(frozen=True, slots=True)
    class Ref:
        a: float
        b: tuple[float, float] = (1.0, 2.0)
        c: bool = False

    @fast_init
    @dataclasses.dataclass(frozen=True, slots=True)
    class Fast:
        a: float
        b: tuple[float, float] = (1.0, 2.0)
        c: bool = False

    for args, kwargs in (((3.0,), {}), ((3.0, (4.0, 5.0)), {}), ((), {"a": 1.0, "c": True}),
                         ((2.0,), {"c": True, "b": (0.0, 0.0)})):
        r, f = Ref(*args, **kwargs), Fast(*args, **kwargs)
        assert dataclasses.astuple(r) == dataclasses.astuple(f)
    f = Fast(1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.a = 2.0  # type: ignore[misc]
    assert dataclasses.replace(f, c=True) == Fast(1.0, (1.0, 2.0), True)
    with pytest.raises(TypeError):
        Fast()  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        Fast(1.0, d=3)  # type: ignore[call-arg]


def test_fast_init_refuses_what_it_does_not_cover() -> None:
    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        a: float

    @dataclasses.dataclass(frozen=True, slots=True)
    class Factory:
        a: list[float] = dataclasses.field(default_factory=list)

    for cls in (NoSlots, Factory):
        with pytest.raises(TypeError):
            fast_init(cls)


def test_the_project_types_keep_their_constructors() -> None:
    s = VehicleState(1.0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert s.rates_frd_rad_s == (0.0, 0.0, 0.0) and s.accel_ned_m_s2 == (0.0, 0.0, 0.0)
    assert Setpoint((1.0, 2.0, 3.0), yaw_rad=0.5) == Setpoint((1.0, 2.0, 3.0), (0.0, 0.0, 0.0),
                                                             (0.0, 0.0, 0.0), 0.5)
    d = ControlDiagnostics((0.0, 0.0), (1.0, 1.0), (0.1, 0.2), 3.0, 0.5, False, True, True)
    assert d.thrust_saturated and hash(d) == hash(dataclasses.replace(d))
