"""Units: the pint registry and the internal µm–s–MPa system.

Every quantity in a scene file is a string with units (``"5 MPa"``,
``"100 Pa*s"``, ``"0.1 MPa*um^2"``) or a plain number for dimensionless
values.  :func:`to_internal` converts it once to the internal system

    length µm, time s, stress MPa (so energy density MPa, viscosity MPa·s,
    mobility µm²/(MPa·s), gradient coefficient MPa·µm²)

and raises :class:`UnitError` with the key and the expected dimension when
the dimension is wrong.
"""
from __future__ import annotations

import functools

__all__ = ["UnitError", "ureg", "to_internal", "format_quantity", "exact_number", "INTERNAL"]

#: internal unit of each dimension name used by the scene schema
INTERNAL = {
    "": "",
    "length": "um",
    "area": "um**2",
    "time": "s",
    "rate": "1/s",
    "stress": "MPa",
    "compliance": "1/MPa",
    "viscosity": "MPa*s",
    "mobility": "um**2/(MPa*s)",
    "gradient_energy": "MPa*um**2",
    "amount": "pmol",
}


class UnitError(ValueError):
    """A quantity with a wrong or unparsable unit."""


@functools.lru_cache(maxsize=1)
def ureg():
    import pint

    reg = pint.UnitRegistry()
    reg.define("um = micrometer")
    return reg


def to_internal(value, dimension: str, key: str = "value") -> float:
    """Convert ``value`` (number or string with units) to the internal unit of ``dimension``.

    A bare number is taken to be in the internal unit already (documented in
    the scene schema).  Strings must carry units unless ``dimension`` is ``""``.
    """
    if isinstance(value, bool):
        raise UnitError(f"{key}: expected a quantity, got a boolean")
    target = INTERNAL[dimension]
    if type(value).__module__ == "numpy" and type(value).__name__.startswith("bool"):
        raise UnitError(f"{key}: expected a quantity, got a boolean")
    if isinstance(value, (int, float)) or (hasattr(value, "dtype") and getattr(value, "ndim", 1) == 0
                                           and value.dtype.kind in "iuf"):
        return float(value)
    if not isinstance(value, str):
        raise UnitError(f"{key}: expected a number or a string such as '5 {target or '1'}', got {value!r}")
    import pint

    reg = ureg()
    try:
        q = reg.Quantity(value.strip())
    except (pint.errors.UndefinedUnitError, pint.errors.DefinitionSyntaxError, ValueError, AttributeError,
            TypeError, SyntaxError) as exc:
        raise UnitError(f"{key}: cannot read {value!r} as a quantity ({exc})") from None
    if not isinstance(q, reg.Quantity):
        return float(q)
    try:
        return float(q.to(target).magnitude) if target else float(q.to("dimensionless").magnitude)
    except pint.errors.DimensionalityError:
        want = target if target else "dimensionless"
        raise UnitError(f"{key}: {value!r} has dimension {q.dimensionality}, expected units of "
                        f"{want} ({dimension or 'dimensionless'})") from None


def exact_number(value: float) -> str:
    """``value`` as text that reads back as the same float: 12 significant digits when they suffice
    (the form resolved scenes always had: "5 MPa", "0.0001 MPa*s"), else :func:`repr`'s 17
    ("9.999999999999999e-05", what "100 Pa*s" converts to)."""
    short = f"{value:.12g}"
    return short if float(short) == value else repr(float(value))


def format_quantity(value: float, dimension: str) -> str | float:
    """The inverse of :func:`to_internal` for writing resolved scenes: reads back bit for bit."""
    unit = INTERNAL[dimension]
    if not unit:
        return float(value)
    return f"{exact_number(value)} {unit.replace('**', '^')}"
