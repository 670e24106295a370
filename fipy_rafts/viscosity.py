"""Viscosity laws of the Kelvin–Voigt membrane (model guide §5).

A law maps the right Cauchy–Green trace ``tr C = |F0|² + φ²`` to η (MPa·s)
and gives dη/d(tr C) for Newton Jacobians.  Laws live in :data:`LAWS`; a new
law is one class with ``value`` and ``derivative`` registered with
:func:`register`, and no solver changes.

``newtonian``
    η = η0.
``strain-sensitive``
    η = η0 [1 + τ (tr C − 3)], τ0 = 17.35 fitted to Kelley et al. (2020).
    Not bounded below: for tr C < 3 − 1/τ it would turn negative; the law
    reports it (:meth:`StrainSensitive.check`) rather than clipping.
"""
from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["ViscosityLaw", "Newtonian", "StrainSensitive", "LAWS", "register", "make_law"]


class ViscosityLaw:
    """Interface: ``value(trC)`` and ``derivative(trC)`` on arrays; ``strain_dependent``."""
    name = "abstract"
    strain_dependent = False

    def value(self, trC):
        raise NotImplementedError

    def derivative(self, trC):
        raise NotImplementedError

    @property
    def reference(self) -> float:
        """η at rest (tr C = 3), for relaxation-time estimates."""
        return float(np.asarray(self.value(np.array(3.0))))


@dataclasses.dataclass(frozen=True)
class Newtonian(ViscosityLaw):
    eta0: float
    name = "newtonian"
    strain_dependent = False

    def value(self, trC):
        return self.eta0 + 0.0 * np.asarray(trC, dtype=float)

    def derivative(self, trC):
        return 0.0 * np.asarray(trC, dtype=float)


@dataclasses.dataclass(frozen=True)
class StrainSensitive(ViscosityLaw):
    eta0: float
    tau: float = 17.35
    name = "strain-sensitive"
    strain_dependent = True

    def value(self, trC):
        return self.eta0 * (1.0 + self.tau * (np.asarray(trC, dtype=float) - 3.0))

    def derivative(self, trC):
        return self.eta0 * self.tau + 0.0 * np.asarray(trC, dtype=float)

    def check(self, trC):
        """Raise ValueError where the law would give η < 0."""
        eta = self.value(trC)
        if np.any(eta < 0):
            raise ValueError(f"strain-sensitive viscosity negative (min tr C = {np.min(trC):.4g} "
                             f"< 3 - 1/tau = {3 - 1 / self.tau:.4g})")


LAWS: dict[str, type] = {"newtonian": Newtonian, "strain-sensitive": StrainSensitive}


def register(name: str):
    """Class decorator adding a law to :data:`LAWS` under ``name``; a scene then selects it with
    ``viscosity.law = name`` (checked when the scene is loaded, so register before loading).  The
    class is built as ``cls(viscosity_config)`` (the scene's ``[viscosity]``: ``eta0``, ``tau``) and
    provides ``value(trC)``, ``derivative(trC)`` and ``strain_dependent``::

        @register("saturating")
        class Saturating(ViscosityLaw):
            strain_dependent = True
            def __init__(self, config):
                self.eta0, self.tau = config.eta0, config.tau
            def value(self, trC):
                return self.eta0 * (1 + self.tau * np.tanh(np.asarray(trC) - 3))
            def derivative(self, trC):
                return self.eta0 * self.tau / np.cosh(np.asarray(trC) - 3) ** 2
    """
    def deco(cls):
        LAWS[name] = cls
        cls.name = name
        return cls
    return deco


def make_law(config) -> ViscosityLaw:
    """Build the law of a scene's ``[viscosity]`` section (or any object with ``law``, ``eta0``, ``tau``)."""
    if config.law == "newtonian":
        return Newtonian(config.eta0)
    if config.law == "strain-sensitive":
        return StrainSensitive(config.eta0, config.tau)
    cls = LAWS[config.law]
    return cls(config)
