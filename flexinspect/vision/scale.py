"""The full scale of an image: the one rule every vision function uses.

A station knows its camera's full scale (its saturation: 255 for 8 bits, 1023, 4095,
16383 or 65535 for 10, 12, 14 and 16 bits, or what the station file says) and the
procedure passes it to every vision function (segmentation, eq. 17, the lead
measurement). Only a caller that does not know it relies on this default, taken from
the array's type: 255 for uint8, 65535 for uint16, 1.0 for a float image within [0, 1]
(else its largest value).
"""

from __future__ import annotations

import math

import numpy as np


def full_scale_of(image: np.ndarray, full_scale: float | None = None) -> float:
    """``full_scale`` when given (a finite number > 0), else the default of the array's
    type (see the module docstring)."""
    if full_scale is not None:
        value = float(full_scale)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"full_scale: must be a finite number > 0 (got {full_scale!r})")
        return value
    arr = np.asarray(image)
    if arr.dtype == np.uint8:
        return 255.0
    if arr.dtype == np.uint16:
        return 65535.0
    if arr.dtype == np.bool_:
        return 1.0
    top = float(np.max(arr)) if arr.size else 1.0
    return 1.0 if top <= 1.0 else top


__all__ = ["full_scale_of"]
