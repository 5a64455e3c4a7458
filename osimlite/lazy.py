"""Names of a package imported on first use (PEP 562), for ``osimlite`` and ``osimlite.ik``: a
command reaches its ``__main__`` without importing NumPy, and ``from package import X`` works as
a plain import would."""
from __future__ import annotations

import importlib
from typing import Callable


def lazy_names(package: str, table: dict[str, str], namespace: dict) -> tuple[Callable, Callable]:
    """(``__getattr__``, ``__dir__``) for ``package`` whose names ``table`` maps to the submodule
    (relative to the package) that defines each; a looked-up name is kept in ``namespace`` (the
    package's globals) so that it is imported once."""
    def __getattr__(name: str):
        mod = table.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{mod}", package), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted(set(namespace) | set(table))
    return __getattr__, __dir__
