"""Unit suffixes of human-edited keys and their conversion to SI (done once, at the edge).

A key in a parameter or operating-point file ends with its unit, e.g. ``rail_volume_cm3``,
``plunger_diameter_mm``, ``icv_spring_rate_N_per_mm``. :data:`UNITS` maps each suffix to
``(factor, offset, si_unit)`` so that ``si = value * factor + offset``.
"""

from __future__ import annotations

import math

UNITS: dict[str, tuple[float, float, str]] = {
    "1": (1.0, 0.0, "-"),
    "m": (1.0, 0.0, "m"),
    "mm": (1e-3, 0.0, "m"),
    "um": (1e-6, 0.0, "m"),
    "mm2": (1e-6, 0.0, "m^2"),
    "cm3": (1e-6, 0.0, "m^3"),
    "cm3_per_rev": (1e-6, 0.0, "m^3/rev"),
    "g": (1e-3, 0.0, "kg"),
    "kg": (1.0, 0.0, "kg"),
    "N": (1.0, 0.0, "N"),
    "N_per_mm": (1e3, 0.0, "N/m"),
    "N_per_um": (1e6, 0.0, "N/m"),
    "N_per_A": (1.0, 0.0, "N/A"),
    "N_s_per_m": (1.0, 0.0, "N s/m"),
    "bar": (1e5, 0.0, "Pa"),
    "GPa": (1e9, 0.0, "Pa"),
    "deg": (math.pi / 180.0, 0.0, "rad"),
    "ms": (1e-3, 0.0, "s"),
    "s": (1.0, 0.0, "s"),
    "rpm": (2.0 * math.pi / 60.0, 0.0, "rad/s"),
    "C": (1.0, 273.15, "K"),
    "K": (1.0, 0.0, "K"),
    "per_K": (1.0, 0.0, "1/K"),
    "A": (1.0, 0.0, "A"),
    "V": (1.0, 0.0, "V"),
    "ohm": (1.0, 0.0, "ohm"),
    "mH": (1e-3, 0.0, "H"),
    "g_per_s": (1e-3, 0.0, "kg/s"),
    "mg_per_s_per_bar": (1e-6 / 1e5, 0.0, "kg/(s Pa)"),
    "percent": (1e-2, 0.0, "-"),
}


def to_si(value, unit: str):
    """Convert ``value`` (number or sequence) given in ``unit`` to SI."""
    factor, offset, _ = UNITS[unit]
    if isinstance(value, (list, tuple)):
        return [v * factor + offset for v in value]
    return value * factor + offset


def from_si(value, unit: str):
    """Inverse of :func:`to_si`."""
    factor, offset, _ = UNITS[unit]
    if isinstance(value, (list, tuple)):
        return [(v - offset) / factor for v in value]
    return (value - offset) / factor
