"""Which compiled kernels run: the one place that loads them (or says why not).

A kernel is an optional C extension with a pure-Python twin of the same floats
(``devices/bldc/_pwm.c`` and ``devices/bldc/pwm.py``). ``pip install`` builds it when a C
compiler and Python's headers are there and goes on without it otherwise (setup.py);
``HIL_PURE_PYTHON=1`` makes every kernel run its Python form. :func:`summary` is the line
``hil run --profile`` prints under its table.
"""

from __future__ import annotations

import importlib
import os

#: module name -> "native" or the reason the Python form runs
FORMS: dict[str, str] = {}


def pure_python() -> bool:
    """``HIL_PURE_PYTHON`` set to anything but "" or "0": the Python forms run."""
    return os.environ.get("HIL_PURE_PYTHON", "") not in ("", "0")


def load_kernel(name: str):
    """The compiled module ``name``, or None (the caller runs its Python form)."""
    if pure_python():
        FORMS[name] = "pure Python (HIL_PURE_PYTHON is set)"
        return None
    try:
        module = importlib.import_module(name)
    except ImportError as error:
        FORMS[name] = f"pure Python (not built: {error})"
        return None
    FORMS[name] = "native"
    return module


def summary() -> str:
    """One line per kernel loaded so far: ``name: native`` or ``name: pure Python (why)``."""
    return "; ".join(f"{name}: {form}" for name, form in sorted(FORMS.items()))
