"""One small generic registry of named variants.

Every kind of named variant of the package lives in a :class:`Registry`:
terrains (:data:`sqp_tan.terrain.TERRAINS`), dynamics
(:data:`sqp_tan.dynamics.DYNAMICS`), policies (:data:`sqp_tan.policies.POLICIES`),
Fisher costs (:data:`sqp_tan.problem.FISHER_COSTS`), Fisher models
(:data:`sqp_tan.fisher_models.FISHER_MODELS`), resampling schemes
(:data:`sqp_tan.resampling.RESAMPLERS`), planning-set rules
(:data:`sqp_tan.planning_set.PLANNING_SETS`), estimators
(:data:`sqp_tan.estimators.ESTIMATORS`), convex solvers
(:data:`sqp_tan.solvers.SOLVERS`) and comparison methods
(:data:`sqp_tan.compare.methods.METHODS`). They share one interface
(``register``, ``get``, ``names``, ``name in registry``) and one error wording,
and the command line takes its choices from them.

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
    hint : str, optional
        Appended to the unknown-name message (e.g. what else is accepted).
    ordered : bool, optional
        :meth:`names` in registration order instead of sorted.
    """

    def __init__(self, kind: str, *, hint: str = "", ordered: bool = False) -> None:
        self.kind = kind
        self.hint = hint
        self.ordered = ordered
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
            hint = f" {self.hint}" if self.hint else ""
            raise UnknownNameError(
                f"unknown {self.kind} {name!r}; valid: {', '.join(self.names())}{hint}"
            ) from None

    __getitem__ = get

    def names(self) -> list[str]:
        """Registered names, sorted (in registration order for an ``ordered`` registry)."""
        return list(self._items) if self.ordered else sorted(self._items)

    def items(self) -> list[tuple[str, Any]]:
        """``(name, variant)`` pairs in the order of :meth:`names`."""
        return [(n, self._items[n]) for n in self.names()]

    def unregister(self, name: str) -> None:
        """Remove ``name`` (e.g. a variant registered by a test)."""
        self._items.pop(name, None)

    def __setitem__(self, name: str, obj: Any) -> None:
        self.register(name, obj)

    def __delitem__(self, name: str) -> None:
        self.unregister(name)

    def __contains__(self, name: object) -> bool:
        try:
            return name in self._items
        except TypeError:  # an unhashable name is not registered
            return False

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self.names())})"
