"""Ligand source α_ξ(x, t) = k_b (Q_L/Q) ι(x) g(t)  (model guide §4).

Time kernels g(t) (1/s, unit integral) live in :data:`KERNELS`; spatial
patterns ι(x) ≥ 0 (mean 1 over the domain) in :data:`PATTERNS`.  Adding one
is a function or class registered there; the solvers only ever call
:meth:`LigandSource.alpha`.

Kernels
    ``gamma``  g(t) = (t − t_d)^(k−1) exp(−(t − t_d)/θ) / (Γ(k) θ^k) for t > t_d.
    ``step``   g(t) = 1/θ on [t_d, t_d + θ).
    ``pulse-train``  N pulses of width θ every period P from t_d, g = 1/(N θ) on each pulse
               (unit integral).  Config keys ``kernel_period`` [2θ] and ``kernel_pulses`` [3] are
               read if the scene has them.
    ``none``   g ≡ 0.
    New kernels: :func:`register_kernel` (any callable g(t) with ``peak_time`` and ``breakpoints()``);
    the solvers never change.
Patterns
    ``uniform`` ι ≡ 1.
    ``spots``   ι ∝ b + Σ_j exp(−|x − c_j|² / (2 r²)), c_j drawn uniformly in the
                domain (at least r from the rim) by numpy's PCG64 with the
                scene's seed (the same seed gives the same pattern on every machine),
                then scaled to mean 1 (area-weighted).
    ``file``    ι read from a ``.npy`` array of values at the cell centres,
                scaled to mean 1.
    User arrays or functions ι(x, y): :func:`user_pattern`, then pass the result to
    :class:`LigandSource` directly.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from .errors import SceneError

__all__ = ["GammaKernel", "StepKernel", "PulseTrainKernel", "NoKernel", "KERNELS", "PATTERNS",
           "LigandSource", "spot_pattern", "spot_centres", "user_pattern", "register_kernel",
           "make_kernel", "make_pattern", "make_ligand"]


@dataclasses.dataclass(frozen=True)
class GammaKernel:
    shape: float = 2.0
    scale: float = 200.0
    delay: float = 0.0

    def __call__(self, t):
        """g(t); at t = t_d the right limit (0 for k > 1, 1/θ for k = 1; 0 is used for k < 1,
        where the density is infinite but integrable)."""
        s = np.asarray(t, dtype=float) - self.delay
        pos = np.where(s > 0, s, 1.0)
        g = np.exp((self.shape - 1) * np.log(pos) - pos / self.scale
                   - math.lgamma(self.shape) - self.shape * math.log(self.scale))
        at_start = 1.0 / self.scale if self.shape == 1.0 else 0.0
        g = np.where(s > 0, g, np.where(s == 0, at_start, 0.0))
        return g if np.ndim(t) else float(g)

    @property
    def peak_time(self) -> float:
        return self.delay + max(self.shape - 1.0, 0.0) * self.scale

    def breakpoints(self):
        return (self.delay,)


@dataclasses.dataclass(frozen=True)
class StepKernel:
    duration: float = 200.0
    delay: float = 0.0

    def __call__(self, t):
        s = np.asarray(t, dtype=float) - self.delay
        g = np.where((s >= 0) & (s < self.duration), 1.0 / self.duration, 0.0)
        return g if np.ndim(t) else float(g)

    @property
    def peak_time(self) -> float:
        return self.delay

    def breakpoints(self):
        return (self.delay, self.delay + self.duration)


@dataclasses.dataclass(frozen=True)
class PulseTrainKernel:
    """``count`` rectangular pulses of ``width`` every ``period`` from ``delay``; unit integral."""

    width: float = 50.0
    period: float = 200.0
    count: int = 3
    delay: float = 0.0

    def __post_init__(self):
        if not (self.width > 0 and self.period >= self.width and self.count >= 1):
            raise ValueError("pulse train: need width > 0, period >= width, count >= 1")

    def __call__(self, t):
        s = np.asarray(t, dtype=float) - self.delay
        index = np.floor(np.where(s >= 0, s, -1.0) / self.period)
        phase = s - index * self.period
        on = (s >= 0) & (index < self.count) & (phase < self.width)
        g = np.where(on, 1.0 / (self.count * self.width), 0.0)
        return g if np.ndim(t) else float(g)

    @property
    def peak_time(self) -> float:
        return self.delay

    def breakpoints(self):
        return tuple(x for j in range(self.count)
                     for x in (self.delay + j * self.period, self.delay + j * self.period + self.width))


@dataclasses.dataclass(frozen=True)
class NoKernel:
    def __call__(self, t):
        return 0.0 * np.asarray(t, dtype=float) if np.ndim(t) else 0.0

    peak_time = 0.0

    def breakpoints(self):
        return ()


KERNELS: dict[str, Callable] = {
    "gamma": lambda c: GammaKernel(c.kernel_shape, c.kernel_scale, c.kernel_delay),
    "step": lambda c: StepKernel(c.kernel_scale, c.kernel_delay),
    "pulse-train": lambda c: PulseTrainKernel(c.kernel_scale,
                                              getattr(c, "kernel_period", 2.0 * c.kernel_scale),
                                              int(getattr(c, "kernel_pulses", 3)), c.kernel_delay),
    "none": lambda c: NoKernel(),
}


def register_kernel(name: str, factory: Callable) -> None:
    """Add a time kernel: ``factory(ligand_config) -> g`` with g(t) (1/s), ``peak_time``, ``breakpoints()``.

    A scene can select it once its name is allowed in ``LigandConfig.kernel``'s choices.
    """
    if not callable(factory):
        raise TypeError("factory must be callable")
    KERNELS[name] = factory


def _normalise(values, weights):
    values = np.asarray(values, dtype=float)
    if np.any(values < 0) or not np.all(np.isfinite(values)):
        raise ValueError("ligand pattern must be finite and >= 0")
    if not np.any(values > 0):
        raise ValueError("ligand pattern has zero mean")
    with np.errstate(over="ignore"):
        mean = np.sum(values * weights) / np.sum(weights)
    if not math.isfinite(mean):
        # huge values (1e308): the weighted sum overflows; scale to [0, 1] first (the result is the same
        # up to rounding; ordinary patterns keep the plain division above, bit for bit)
        values = values / np.max(values)
        mean = np.sum(values * weights) / np.sum(weights)
    if not mean > 0:
        raise ValueError("ligand pattern has zero mean")
    return values / mean


def spot_centres(count, radius, seed, domain_radius, shape="disk"):
    """Spot centres: uniform in the disk of radius R − r (or the square [−(R − r), R − r]²).

    Drawn with numpy's PCG64 bit generator from ``seed`` (``Generator.random`` doubles), whose
    stream is specified and identical on every platform, so the same seed gives the same pattern
    on every machine.
    """
    rng = np.random.Generator(np.random.PCG64(seed))
    inner = max(domain_radius - radius, 0.0)
    if shape == "disk":
        r = inner * np.sqrt(rng.random(count))
        a = 2 * np.pi * rng.random(count)
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    return (2 * rng.random((count, 2)) - 1) * inner


def spot_pattern(points, weights, count, radius, background, seed, domain_radius, shape="disk"):
    """ι ∝ b + Σ_j exp(−|x − c_j|²/(2 r²)) at seeded centres (:func:`spot_centres`); mean 1 over the
    weighted points (weights: cell areas)."""
    centres = spot_centres(count, radius, seed, domain_radius, shape)
    points = np.asarray(points, dtype=float)
    d2 = ((points[:, None, :] - centres[None, :, :]) ** 2).sum(-1)
    values = background + np.exp(-d2 / (2 * radius ** 2)).sum(1)
    return _normalise(values, weights)


PATTERNS: dict[str, Callable] = {
    "uniform": lambda c, pts, w, R, shape: np.ones(len(pts)),
    "spots": lambda c, pts, w, R, shape: spot_pattern(pts, w, c.spot_count, c.spot_radius, c.background,
                                                     c.seed, R, shape),
    "file": lambda c, pts, w, R, shape: _file_pattern(c.pattern_file, w, getattr(c, "pattern_file_sha256", None)),
}


def _file_pattern(path, weights, sha256=None):
    """ι from a .npy file of one value per cell (checked at scene load; the count here, and its content
    against the digest the scene recorded, so a file replaced between loading and running is refused)."""
    import hashlib
    import io
    try:
        data = open(path, "rb").read()
    except OSError as exc:
        raise SceneError(f"ligand.pattern_file: {path}: cannot read it ({exc.strerror})") from None
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        raise SceneError(f"ligand.pattern_file: {path}: its content changed since the scene was loaded")
    values = np.load(io.BytesIO(data), allow_pickle=False)
    if np.shape(values) != np.shape(weights):
        raise SceneError(f"ligand.pattern_file: {path} has {np.size(values)} values, the mesh has "
                         f"{np.size(weights)} cells")
    return _normalise(values, weights)


def user_pattern(values, points, weights):
    """ι from a user array (values at ``points``) or a function ``f(x, y)``, scaled to mean 1.

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.array([[0.0, 0.0], [1.0, 0.0]]); w = np.array([1.0, 3.0])
    >>> user_pattern(lambda x, y: 1 + x, pts, w).tolist()
    [0.5714285714285714, 1.1428571428571428]
    """
    points = np.asarray(points, dtype=float)
    if callable(values):
        values = np.broadcast_to(np.asarray(values(points[:, 0], points[:, 1]), dtype=float),
                                 (len(points),))
    values = np.asarray(values, dtype=float)
    if values.shape != (len(points),):
        raise ValueError(f"ligand pattern has shape {values.shape} for {len(points)} points")
    return _normalise(values, np.asarray(weights, dtype=float))


def make_kernel(config):
    return KERNELS[config.kernel](config)


def make_pattern(config, points, weights, domain_radius, shape="disk"):
    values = PATTERNS[config.pattern](config, np.asarray(points), np.asarray(weights), domain_radius, shape)
    if len(values) != len(points):
        raise ValueError(f"ligand pattern has {len(values)} values for {len(points)} points")
    return values


class LigandSource:
    """α_ξ(x, t) = k_b (Q_L/Q) ι(x) g(t).

    Parameters
    ----------
    kernel : callable g(t)
    pattern : ndarray ι at the solver's points (mean 1), or None for uniform (scalar output)
    binding_rate, amount_ratio : float
        k_b and Q_L/Q.
    """

    def __init__(self, kernel, pattern, binding_rate, amount_ratio):
        self.kernel = kernel
        self.pattern = None if pattern is None else np.asarray(pattern, dtype=float)
        self.binding_rate = float(binding_rate)
        self.amount_ratio = float(amount_ratio)

    def amplitude(self, t) -> float:
        """k_b (Q_L/Q) g(t): the domain mean of α at time t."""
        return self.binding_rate * self.amount_ratio * self.kernel(t)

    def alpha(self, t):
        a = self.amplitude(t)
        return a if self.pattern is None else a * self.pattern


def make_ligand(ligand_config, physics, points=None, weights=None, domain_radius=None, shape="disk"):
    """The scene's source; without ``points`` a uniform (well-mixed) source."""
    kernel = make_kernel(ligand_config)
    pattern = None
    if points is not None:
        pattern = make_pattern(ligand_config, points, weights, domain_radius, shape)
    return LigandSource(kernel, pattern, physics.binding_rate, ligand_config.amount_ratio)
