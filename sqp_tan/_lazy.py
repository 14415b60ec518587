"""Lazy attributes of a package (PEP 562), so that importing it stays fast."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any


def lazy_attributes(package: str, names: Mapping[str, Iterable[str]],
                    modules: Iterable[str], public: Iterable[str],
                    namespace: dict[str, Any]) -> tuple[Callable[[str], Any],
                                                        Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of a package whose names load on first use.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    names : mapping
        ``submodule -> names it defines`` that the package re-exports.
    modules : iterable of str, or mapping
        Submodules that are attributes of the package; a mapping
        ``attribute -> submodule path`` when an attribute names a module at
        another path (``"scp" -> "planning.scp"``).
    public : iterable of str
        The package's ``__all__``.
    namespace : dict
        The package's ``globals()``; a loaded name is stored there, so that the
        next look-up does not call ``__getattr__`` again.

    Returns
    -------
    tuple of callable
        ``(__getattr__, __dir__)`` to assign at module level.
    """
    home = {name: mod for mod, ns in names.items() for name in ns}
    mods = dict(modules) if isinstance(modules, Mapping) else {m: m for m in modules}
    public = tuple(public)

    def __getattr__(name: str) -> Any:
        if name in home:
            value = getattr(importlib.import_module(f".{home[name]}", package), name)
        elif name in mods:
            value = importlib.import_module(f".{mods[name]}", package)
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__
