"""Registries: one per kind of component, so that adding a component is one class in one place.

A registry maps a name (the ``kind`` a scenario file writes, a CLI choice) to the class that
implements it. The schema, the CLI's choices, the documentation and the loader all read the
registry, so a registered class is everywhere at once.

A registry of one entry:

>>> from mascot_mj.registry import Registry
>>> solvers = Registry("transport solver")
>>> @solvers.register
... class Exact:
...     name = "exact"
>>> solvers.names(), solvers["exact"].__name__
(('exact',), 'Exact')
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """Named classes of one component kind, in registration order.

    Parameters
    ----------
    what : str
        What the entries are, for messages (``"shape kind"``).
    """

    def __init__(self, what: str):
        self.what = what
        self._entries: dict[str, type[T]] = {}

    def register(self, cls: type[T]) -> type[T]:
        """Add ``cls`` under its ``name`` attribute; usable as a class decorator.

        Raises
        ------
        ValueError
            When ``cls`` has no string ``name`` or the name is taken by another class.
        """
        name = getattr(cls, "name", None)
        if not isinstance(name, str) or not name:
            raise ValueError(f"a {self.what} needs a non-empty string `name`, got {name!r}")
        if self._entries.get(name, cls) is not cls:
            raise ValueError(f"{self.what} {name!r} is already registered by "
                             f"{self._entries[name].__qualname__}")
        self._entries[name] = cls
        return cls

    def unregister(self, name: str) -> None:
        """Remove the entry ``name`` (a test's or plug-in's own, when it is done with it)."""
        del self._entries[name]

    def names(self) -> tuple[str, ...]:
        """Every registered name, in registration order."""
        return tuple(self._entries)

    def items(self):
        """(name, class) pairs, in registration order."""
        return self._entries.items()

    def __getitem__(self, name: str) -> type[T]:
        return self._entries[name]

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)
