"""Name -> implementation tables: the open seams of the package.

Batch engines (:data:`adp_ti.batch.engines.ENGINES`), point-cloud readers
(:data:`adp_ti.io.readers.READERS`, keyed by file extension) and baseline planners
(:data:`adp_ti.baselines.registry.BASELINES`) are each one :class:`Registry`, as OMPL's
planner factory maps a planner's name to its allocator: a new engine, reader or baseline
is one module plus one registration line (``@ENGINES.register("name")``), and asking for
an unknown name raises a :class:`~adp_ti.errors.ConfigError` that lists the registered
ones.
"""

from __future__ import annotations

from typing import Generic, Iterator, Optional, TypeVar

from .errors import ConfigError

T = TypeVar("T")


class Registry(Generic[T]):
    """An ordered table of named implementations (registration order is kept).

    Args:
        kind: what the entries are, for messages (``"engine"``, ``"baseline"``, ...).
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, T] = {}

    def register(self, name: str, obj: Optional[T] = None, *, replace: bool = False):
        """Register ``obj`` under ``name``; without ``obj``, a decorator that registers
        what it decorates (and returns it unchanged).  A name taken already raises
        :class:`ConfigError` unless ``replace``."""
        if not isinstance(name, str) or not name:
            raise ConfigError(f"a {self.kind} name must be a non-empty string, got {name!r}")

        def add(o: T) -> T:
            if name in self._entries and not replace and self._entries[name] is not o:
                raise ConfigError(f"a {self.kind} named {name!r} is registered already; pick another "
                                  "name or pass replace=True")
            self._entries[name] = o
            return o

        return add if obj is None else add(obj)

    def unregister(self, name: str) -> T:
        """Remove ``name`` and return what was registered under it."""
        self.get(name)
        return self._entries.pop(name)

    def get(self, name: str, label: Optional[str] = None) -> T:
        """The entry of ``name``; an unknown name raises :class:`ConfigError` listing the
        registered names (``label`` names the argument in the message, default the kind)."""
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise ConfigError(f"{label or self.kind} must be one of {', '.join(self._entries)}, "
                              f"got {name!r}") from None

    def names(self) -> tuple[str, ...]:
        """The registered names, in registration order."""
        return tuple(self._entries)

    def __contains__(self, name) -> bool:
        try:
            return name in self._entries
        except TypeError:
            return False

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._entries))

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self._entries)})"


__all__ = ["Registry"]
