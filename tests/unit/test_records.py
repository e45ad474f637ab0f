"""mavlayer.records.fast_init: the same records as the dataclass's own __init__, still frozen."""

from __future__ import annotations

import dataclasses
import math
import pickle

import pytest

from mavform.laws.safety import FilterDecision, FilterObstacle
from mavform.laws.signals import Obstacle, VehicleState
from mavlayer.records import fast_init


@dataclasses.dataclass(frozen=True)
class _Plain:
    a: float
    b: str
    c: int = 3
    d: tuple[int, ...] = ()


@fast_init
@dataclasses.dataclass(frozen=True)
class _Fast:
    a: float
    b: str
    c: int = 3
    d: tuple[int, ...] = ()


def test_same_fields_equality_hash_repr_replace_and_pickle_as_the_generated_init() -> None:
    for args in [(1.5, "x"), (-0.0, "", 7), (math.inf, "y", 0, (1, 2))]:
        plain, fast = _Plain(*args), _Fast(*args)
        assert dataclasses.astuple(plain) == dataclasses.astuple(fast)
        assert fast == _Fast(*args) and hash(fast) == hash(_Fast(*args))
        assert repr(fast) == repr(plain).replace("_Plain", "_Fast")
        assert dataclasses.replace(fast, c=9).c == 9
        assert pickle.loads(pickle.dumps(fast)) == fast
    assert _Fast(a=1.0, b="k", d=(4,)) == _Fast(1.0, "k", 3, (4,))


def test_still_frozen() -> None:
    fast = _Fast(1.0, "x")
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.a = 2.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        del fast.b  # type: ignore[misc]


def test_wrong_arguments_fail_as_before() -> None:
    with pytest.raises(TypeError):
        _Fast(1.0)  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        _Fast(1.0, "x", 3, (), 5)  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        _Fast(1.0, "x", e=2)  # type: ignore[call-arg]


def test_refuses_what_it_does_not_take() -> None:
    @dataclasses.dataclass
    class Mutable:
        a: float

    @dataclasses.dataclass(frozen=True, slots=True)
    class Slotted:
        a: float

    @dataclasses.dataclass(frozen=True)
    class PostInit:
        a: float

        def __post_init__(self) -> None:
            pass

    @dataclasses.dataclass(frozen=True)
    class Factory:
        a: list[int] = dataclasses.field(default_factory=list)

    @dataclasses.dataclass(frozen=True)
    class NoInit:
        a: float = dataclasses.field(default=0.0, init=False)

    @dataclasses.dataclass(frozen=True)
    class KwOnly:
        a: float = dataclasses.field(kw_only=True)

    for cls in (Mutable, Slotted, PostInit, Factory, NoInit, KwOnly, int):
        with pytest.raises(TypeError):
            fast_init(cls)


def test_the_laws_records_use_it() -> None:
    # The hot records of the laws: built per UAV and tick (mavlayer.records' docstring).
    for cls in (VehicleState, Obstacle, FilterObstacle, FilterDecision):
        assert cls.__init__.__qualname__ == f"{cls.__qualname__}.__init__"
        assert "_record_dict_" in cls.__init__.__code__.co_varnames
    obs = FilterObstacle("uav-2", 1.0, 2.0, 3.0, 4.0)
    assert obs.member is False and obs == FilterObstacle("uav-2", 1.0, 2.0, 3.0, 4.0, False)
