"""Package names imported on first use (PEP 562).

The command line imports the stages' option classes at start-up; a package
whose ``__init__`` imported its heavy submodules eagerly would load them
for every command, a remesh included.
"""

from __future__ import annotations

import importlib


def lazy_exports(namespace: dict, exports: dict[str, str]):
    """A module ``__getattr__`` that imports each of ``exports`` (name -> submodule) on first use.

    The value is then kept in ``namespace`` (the package's ``globals()``), so
    later lookups do not come here. Usage, in a package's ``__init__``::

        _EXPORTS = {"read_bcc": "knitfab.yarn.bcc", ...}
        __all__ = list(_EXPORTS)
        __getattr__ = lazy_exports(globals(), _EXPORTS)
    """
    package = namespace["__name__"]

    def __getattr__(name: str):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    return __getattr__
