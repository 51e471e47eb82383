"""Fast constructors for the frozen, slotted value types the physics loop builds every step.

A frozen dataclass's generated ``__init__`` sets each field through ``object.__setattr__``, which costs
about twice as much as writing the slots through their descriptors. ``fast_constructor(cls)`` returns a
function taking *all* fields positionally (no defaults: a field added to the class makes every call
fail loudly rather than leave a slot unset) that builds an instance equal to ``cls(*args)``. Only for
classes without ``__post_init__`` (nothing to validate).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def fast_constructor(cls: type[T]) -> Callable[..., T]:
    names = [f.name for f in dataclasses.fields(cls)]     # type: ignore[arg-type]
    if hasattr(cls, "__post_init__") or not hasattr(cls, "__slots__"):
        raise TypeError(f"{cls.__name__}: fast_constructor needs a slotted class without __post_init__")
    env: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    body = ["def make(" + ", ".join(names) + "):", "    o = _new(_cls)"]
    for i, n in enumerate(names):
        env[f"_s{i}"] = getattr(cls, n).__set__          # the slot's member descriptor
        body.append(f"    _s{i}(o, {n})")
    body.append("    return o")
    exec("\n".join(body), env)                            # noqa: S102 - generated from field names only
    make: Callable[..., T] = env["make"]
    make.__doc__ = f"{cls.__name__}(*fields), built slot by slot (see sitl.dynamics.frozen)"
    return make
