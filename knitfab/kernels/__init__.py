"""warp-lang kernels (yarn contact, separation, relaxation), on the CPU by default.

:func:`warp` initialises warp once, quietly, with its kernel cache where
``KNITFAB_WARP_CACHE`` says (default: warp's own, ``~/.cache/warp``), so a
module compiles once per machine and loads in milliseconds afterwards.
:func:`device` checks a ``--device`` choice ("cpu", "cuda", "cuda:N").
"""

from __future__ import annotations

import os

_WARP = None


def warp():
    """The initialised ``warp`` module."""
    global _WARP
    if _WARP is None:
        import warp as wp

        # no greeting, no "module loaded" lines; warnings still show
        wp.config.log_level = wp.LOG_WARNING
        cache = os.environ.get("KNITFAB_WARP_CACHE")
        if cache:
            wp.config.kernel_cache_dir = cache
        # warp's native library says on stderr that it finds no CUDA driver, which on a machine
        # without a GPU is what we expect: keep that line out of the command's output
        saved = os.dup(2)
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 2)
                wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        _WARP = wp
    return _WARP


def device(name: str | None = None) -> str:
    """A warp device name: "cpu" by default; "cuda" or "cuda:N" when warp sees that GPU.

    Raises
    ------
    ValueError
        The device is not known or not present (the message lists those present).
    """
    wp = warp()
    name = name or "cpu"
    present = [str(d) for d in wp.get_devices()]
    if name == "cuda" and any(d.startswith("cuda") for d in present):
        return "cuda:0"
    if name not in present:
        raise ValueError(f"no warp device {name!r} here; present: {', '.join(present)}")
    return name
