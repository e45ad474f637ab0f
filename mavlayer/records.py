"""Frozen value records that are cheap to build: :func:`fast_init` for frozen dataclasses.

A frozen dataclass's generated ``__init__`` sets each field through
``object.__setattr__`` (its own ``__setattr__`` refuses), which in CPython
3.11 costs about 120 ns a field: a 10-field record takes 1.2 us to build
against 0.24 us unfrozen. The laws build several records per UAV and tick
(commands, diagnostics, filter decisions, states), so at 250 UAVs a fifth of
the protected law's time went into those ``__init__`` calls.

:func:`fast_init` replaces the generated ``__init__`` of a frozen, dict-based
dataclass by one that writes the instance's ``__dict__`` directly (0.44 us
for 10 fields). Everything else is the dataclass's own: assignment still
raises :class:`dataclasses.FrozenInstanceError`, and ``__eq__``,
``__hash__``, ``__repr__``, ``replace`` and pickling are unchanged. It takes
only the simple case (every field in ``__init__``, plain defaults, no
``__post_init__``, no slots) and refuses anything else, so it cannot change
what a record holds.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")

_DICT = "_record_dict_"
"""The local name of the instance dict in the generated ``__init__`` (no field is called so)."""


def fast_init(cls: type[T]) -> type[T]:
    """Give frozen dataclass ``cls`` an ``__init__`` that fills ``__dict__`` directly."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise TypeError(f"{cls.__name__}: fast_init is for frozen dataclasses")
    if "__slots__" in cls.__dict__ or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: fast_init takes no slots and no __post_init__")
    args: list[str] = []
    body: list[str] = []
    defaults: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{f.name}: fast_init takes plain positional fields")
        if f.name == _DICT:
            raise TypeError(f"{cls.__name__}: a field may not be called {_DICT}")
        if f.default is dataclasses.MISSING:
            if defaults:
                raise TypeError(f"{cls.__name__}.{f.name}: a field without default after one with")
            args.append(f.name)
        else:
            defaults[f"_default_{f.name}"] = f.default
            args.append(f"{f.name}=_default_{f.name}")
        body.append(f"    {_DICT}[{f.name!r}] = {f.name}")
    source = (
        f"def __init__(self, {', '.join(args)}):\n"
        f"    {_DICT} = self.__dict__\n" + ("\n".join(body) or "    pass") + "\n"
    )
    namespace: dict[str, Any] = dict(defaults)
    exec(source, namespace)
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init  # type: ignore[method-assign]
    return cls


__all__ = ["fast_init"]
