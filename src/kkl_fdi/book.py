"""Helpers for the book's notebooks."""
from __future__ import annotations

import numpy as np


def glue(name: str, value, display: bool = False):
    """``myst_nb.glue`` that stores numpy scalars as plain Python numbers, so that format specs such as
    ``{glue:text}`key:.3f``` work on every glued number (myst-nb cannot format ``np.float64(...)``)."""
    from myst_nb import glue as _glue
    if isinstance(value, np.generic):
        value = value.item()
    return _glue(name, value, display=display)
