"""One small generic registry of named variants.

>>> from sqp_tan.registry import Registry
>>> colours = Registry("colour")
>>> @colours.register("red")
... def _red():
...     return "#f00"
>>> colours.names(), colours.get("red")()
(['red'], '#f00')
>>> colours.get("blue")
Traceback (most recent call last):
...
sqp_tan.errors.UnknownNameError: unknown colour 'blue'; valid: red
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from .errors import UnknownNameError

__all__ = ["Registry"]


class Registry:
    """Named variants of one kind: ``register``, ``get``, ``names``.

    Parameters
    ----------
    kind : str
        What the names name, used in the error message (``"fisher_model"``).
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, Any] = {}

    def register(self, name: str, obj: Any = None) -> Any:
        """Register ``obj`` under ``name``; without ``obj``, a decorator.

        Parameters
        ----------
        name : str
        obj : object, optional

        Returns
        -------
        object
            ``obj`` (or the decorator).
        """
        if not isinstance(name, str) or not name:
            raise TypeError(f"a {self.kind} name must be a non-empty string; got {name!r}")
        if obj is None:
            def deco(o: Callable) -> Callable:
                self._items[name] = o
                return o

            return deco
        self._items[name] = obj
        return obj

    def get(self, name: str) -> Any:
        """The variant registered under ``name``.

        Raises
        ------
        UnknownNameError
            Unknown ``name``; the message lists the valid names.
        """
        try:
            return self._items[name]
        except (KeyError, TypeError):
            raise UnknownNameError(
                f"unknown {self.kind} {name!r}; valid: {', '.join(self.names())}") from None

    def names(self) -> list[str]:
        """Sorted registered names."""
        return sorted(self._items)

    def unregister(self, name: str) -> None:
        """Remove ``name`` (e.g. a variant registered by a test)."""
        self._items.pop(name, None)

    def __contains__(self, name: object) -> bool:
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self.names())})"
