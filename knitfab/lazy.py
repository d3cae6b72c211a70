"""Package names imported on first use (PEP 562).

The command line imports the stages' option classes at start-up; a package
whose ``__init__`` imported its heavy submodules eagerly would load them
for every command, a remesh included.
"""

from __future__ import annotations

import importlib


def lazy_exports(namespace: dict, by_module: dict[str, tuple[str, ...]]):
    """A module ``__getattr__`` that imports each name of ``by_module`` (submodule -> names) on first
    use, and the names, for ``__all__``.

    The value is then kept in ``namespace`` (the package's ``globals()``), so
    later lookups do not come here. Usage, in a package's ``__init__``::

        __getattr__, __all__ = lazy_exports(globals(), {"knitfab.yarn.bcc": ("read_bcc", ...), ...})
    """
    package = namespace["__name__"]
    exports = {name: module for module, names in by_module.items() for name in names}

    def __getattr__(name: str):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    return __getattr__, list(exports)
