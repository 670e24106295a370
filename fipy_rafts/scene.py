"""Scenes: one run's geometry, parameters, laws, solver settings and outputs.

A scene is a TOML file with the sections below.  :func:`load_scene` reads it,
converts every quantity once to the internal µm–s–MPa system
(:mod:`fipy_rafts.units`), fills defaults, validates, and returns a frozen
:class:`Scene`.  ``overrides`` (the CLI's ``--set section.key=value``) are
applied before validation.  Any problem raises :class:`SceneError` with one
line naming the key and what is allowed; nothing is written for an invalid
scene.

Sections and keys (defaults in brackets) are documented on the dataclasses
below; ``fipy-rafts show-defaults`` prints them all.
"""
from __future__ import annotations

import dataclasses
import difflib
import hashlib
import logging
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from .bdf import ORDERS as BDF_ORDERS
from .errors import SceneError
from .mesh import MAX_CELLS, MeshSpec
from .parameters import PARAMETER_SETS
from .units import INTERNAL, UnitError, format_quantity, to_internal

log = logging.getLogger(__name__)

__all__ = ["SceneError", "Scene", "load_scene", "scene_from_dict", "SECTIONS",
           "MeshConfig", "Physics", "ViscosityConfig", "LigandConfig", "InitialConfig",
           "TimeConfig", "SolverConfig", "ObservablesConfig", "OutputConfig", "SceneInfo"]


# ---------------------------------------------------------------- field helpers
def _f(default, kind, doc, check=None, choices=None):
    """A schema field: ``kind`` is a dimension name of :data:`units.INTERNAL`,
    or one of "str", "int", "bool", "choice", "list:<dimension>"."""
    return dataclasses.field(default=default, metadata={"kind": kind, "doc": doc, "check": check,
                                                        "choices": choices})


def _positive(x):
    return None if x > 0 else "must be > 0"


def _nonneg(x):
    return None if x >= 0 else "must be >= 0"


def _fraction(x):
    return None if 0 <= x <= 1 else "must lie in [0, 1]"


def _open_fraction(x):
    return None if 0 < x < 1 else "must lie in (0, 1)"


#: largest stress-like parameter accepted (MPa): 1 TPa, stiffer than diamond; larger values
#: overflow the mechanics and the dispersion relation
MAX_STRESS = 1e6


def _at_most_max_stress(x):
    return None if x <= MAX_STRESS else f"must be <= {MAX_STRESS:g} MPa (1 TPa)"


def _positive_stress(x):
    return _positive(x) or _at_most_max_stress(x)


#: smallest modulus accepted (MPa): 1 Pa, a millionth of the softest membrane; smaller ones overflow the
#: rest state (p_o / G ~ 1e300)
MIN_MODULUS = 1e-6


def _modulus(x):
    return _positive_stress(x) or (None if x >= MIN_MODULUS else f"must be >= {MIN_MODULUS:g} MPa (1 Pa)")


#: most ligand spots a scene may ask for (the pattern evaluates cells x spots distances)
MAX_SPOTS = 10_000


def _nonneg_stress(x):
    return _nonneg(x) or _at_most_max_stress(x)


def _seed(n):
    return None if n >= 0 else "must be >= 0"


#: a scene name is a plain file name: letters, digits, '.', '_', '-', starting with a letter or digit
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def _plain_name(name):
    return None if NAME_PATTERN.fullmatch(name) else \
        "must be a plain name (letters, digits, '.', '_', '-', starting with a letter or digit, at most 100)"


# ---------------------------------------------------------------- sections
@dataclasses.dataclass(frozen=True)
class SceneInfo:
    """[scene]: what the run is."""
    name: str = _f("unnamed", "str", "short name, used for the results folder <output.directory>/<name>",
                   _plain_name)
    description: str = _f("", "str", "free text")
    model: str = _f("full", "choice", "which physics: full (species + mechanics), species "
                    "(phi = 1 + prescribed), mechanics (given species), well-mixed (0D ODEs)",
                    choices=("full", "species", "mechanics", "well-mixed"))


@dataclasses.dataclass(frozen=True)
class MeshConfig:
    """[mesh]: Gmsh geometry (geometry/*.geo)."""
    shape: str = _f("disk", "choice", "domain shape", choices=("disk", "square"))
    radius: float = _f(5.0, "length", "disk radius R (square: half side)", _positive)
    cell_size: float = _f(0.25, "length", "target triangle edge in the bulk", _positive)
    rim_size: float | None = _f(None, "length", "edge at the rim (default: cell_size)", _positive)
    rim_width: float = _f(1.0, "length", "band over which rim_size grades to cell_size", _positive)


@dataclasses.dataclass(frozen=True)
class Physics:
    """[parameters]: physical parameters (model guide §2–§6), internal units µm, s, MPa."""
    set: str = _f("consistent", "choice", "named parameter set for epsilon and gamma (model guide §6)",
                  choices=tuple(PARAMETER_SETS))
    young_modulus: float = _f(5.0, "stress", "Young's modulus E (G = E/3); paper range 2-13 MPa",
                              _modulus)
    outer_pressure: float = _f(0.8, "stress", "outer pressure p_o of the follower traction; 0-1.2 MPa",
                               _nonneg_stress)
    mobility_xi: float = _f(70.0, "mobility", "mobility L of GPCR (7e-17 m^2/(Pa s))", _positive)
    mobility_zeta: float = _f(70.0, "mobility", "mobility L of MRP", _positive)
    mobility_law: str = _f("constant", "choice", "constant L, or degenerate L n (1 - n) (option, "
                           "not the paper's)", choices=("constant", "degenerate"))
    well_compliance: float | None = _f(None, "compliance", "epsilon of the double well "
                                       "(1/(2 eps)) n(1-n)(1-2n); default from the set", _positive)
    gradient_coefficient: float | None = _f(None, "gradient_energy", "gamma of -gamma lap n; default "
                                            "from the set", _positive)
    coupling_xi: float = _f(5.25, "stress", "w_xi, thickening coupling of GPCR", _nonneg_stress)
    coupling_zeta: float = _f(2.25, "stress", "w_zeta, thickening coupling of MRP", _nonneg_stress)
    coupling_scaling: str = _f("proportional", "choice", "fixed w_i, or w_i * E / coupling_reference_modulus",
                               choices=("fixed", "proportional"))
    coupling_reference_modulus: float = _f(10.0, "stress", "E at which w_i take their table values "
                                           "(10 MPa: rest state stable for E in 2-13 MPa, see stability)",
                                           _modulus)
    binding_rate: float = _f(5.18, "", "k_b of the ligand source alpha = k_b (Q_L/Q) iota g(t)", _nonneg)
    decay_xi: float = _f(1.1e-3, "rate", "delta_xi, GPCR deactivation", _nonneg)
    decay_zeta: float = _f(1e-7, "rate", "delta_zeta, MRP deactivation", _nonneg)
    inhibition_xi: float = _f(1.25e-2, "rate", "beta_xi_zeta, MRP inhibition of GPCR", _nonneg)
    activation_zeta: float = _f(1.28e-2, "rate", "beta_zeta_xi, GPCR activation of MRP", _nonneg)
    density_ratio: float = _f(1.35, "", "rho_P / rho_L of the K_r mixture rule", _positive)
    include_zeta: bool = _f(True, "bool", "solve the MRP species (false: zeta stays at its initial value)")

    @property
    def shear_modulus(self) -> float:
        return self.young_modulus / 3.0

    @property
    def epsilon(self) -> float:
        return PARAMETER_SETS[self.set]["well_compliance"] if self.well_compliance is None \
            else self.well_compliance

    @property
    def gamma(self) -> float:
        return PARAMETER_SETS[self.set]["gradient_coefficient"] if self.gradient_coefficient is None \
            else self.gradient_coefficient

    @property
    def couplings(self) -> tuple[float, float]:
        """Effective (w_xi, w_zeta) after the scaling with E."""
        s = self.young_modulus / self.coupling_reference_modulus if self.coupling_scaling == "proportional" \
            else 1.0
        return self.coupling_xi * s, self.coupling_zeta * s


def _registered_laws() -> tuple:
    """The viscosity laws a scene may name: the built-in ones and any registered since import."""
    from .viscosity import LAWS
    return tuple(LAWS)


@dataclasses.dataclass(frozen=True)
class ViscosityConfig:
    """[viscosity]: Kelvin-Voigt viscosity law (model guide §5; fipy_rafts.viscosity)."""
    law: str = _f("strain-sensitive", "choice", "a registered law (fipy_rafts.viscosity.LAWS: newtonian, "
                  "strain-sensitive, or one a script added with fipy_rafts.viscosity.register)",
                  choices=lambda: _registered_laws())
    eta0: float = _f(1e-4, "viscosity", "eta (newtonian) or eta0 (strain-sensitive); 100 Pa s", _nonneg)
    tau: float = _f(17.35, "", "strain sensitivity tau of eta0 [1 + tau (tr C - 3)]", _nonneg)


@dataclasses.dataclass(frozen=True)
class LigandConfig:
    """[ligand]: source alpha_xi = k_b (Q_L/Q) iota(x) g(t) (fipy_rafts.ligand)."""
    amount_ratio: float = _f(0.6, "", "Q_L / Q, the amount of ligand", _nonneg)
    kernel: str = _f("gamma", "choice", "time kernel g(t)", choices=("gamma", "step", "none"))
    kernel_shape: float = _f(2.0, "", "Gamma shape k", _positive)
    kernel_scale: float = _f(200.0, "time", "Gamma scale theta (step: duration)", _positive)
    kernel_delay: float = _f(0.0, "time", "time shift of the kernel", _nonneg)
    pattern: str = _f("spots", "choice", "spatial pattern iota(x), mean 1 over the domain",
                      choices=("uniform", "spots", "file"))
    spot_count: int = _f(6, "int", "number of Gaussian spots",
                         lambda n: None if 1 <= n <= MAX_SPOTS else f"must lie in [1, {MAX_SPOTS}]")
    spot_radius: float = _f(0.8, "length", "Gaussian spot radius", _positive)
    background: float = _f(0.2, "", "background level between spots (before normalisation)", _nonneg)
    seed: int = _f(1, "int", "seed of the spot positions (same seed, same pattern)", _seed)
    pattern_file: str = _f("", "str", "npy file of iota at cell centres (pattern = 'file'); a relative path "
                           "is relative to the scene file's folder")
    pattern_file_sha256: str | None = _f(None, "str", "SHA-256 of the pattern file's bytes (written in the "
                                         "resolved scene; the run refuses a file whose content differs)")


@dataclasses.dataclass(frozen=True)
class InitialConfig:
    """[initial]: initial state (u = 0)."""
    xi: float = _f(0.1, "", "initial GPCR fraction xi0", _fraction)
    zeta: float = _f(0.01, "", "initial MRP fraction zeta0", _fraction)
    noise: float = _f(0.0, "", "amplitude of uniform random noise added to xi", _nonneg)
    noise_seed: int = _f(0, "int", "seed of the noise", _seed)


@dataclasses.dataclass(frozen=True)
class TimeConfig:
    """[time]: time span and step control."""
    end: float = _f(3600.0, "time", "final time", _positive)
    dt_initial: float = _f(1.0, "time", "first step", _positive)
    dt_min: float = _f(1e-7, "time", "smallest step; reaching it stops the run", _positive)
    dt_max: float = _f(20.0, "time", "largest step", _positive)
    adaptive: bool = _f(True, "bool", "adapt the step to the error estimate")
    scheme: str = _f("bdf2", "choice", "time integrator of the coupled step: variable-step bdf2 (second "
                     "order; the first step is bdf1) or bdf1 (backward Euler)", choices=tuple(f"bdf{p}" for p in BDF_ORDERS))
    tolerance: float = _f(1e-3, "", "local error tolerance of the adaptive step", _positive)
    error_norm: str = _f("max", "choice", "norm of the local error estimate over the cells: max, or the "
                         "area-weighted root mean square", choices=("max", "rms"))
    growth_limit: float = _f(0.5, "", "keep s_max*dt <= this, s_max the fastest linear growth rate of the "
                             "cells still in the linear regime (resolves the onset of the spinodal burst; "
                             "0 disables)", _nonneg)


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """[solver]: nonlinear and linear solvers."""
    coupling: str = _f("anderson", "choice", "staggered sweeps: plain Gauss-Seidel or accelerated",
                       choices=("gauss-seidel", "aitken", "anderson", "anderson-reuse"))
    coupling_tolerance: float = _f(1e-6, "", "relative coupled residual per step", _positive)
    fixed_stress: bool = _f(True, "bool", "fixed-stress split: species solves include the local mechanical "
                            "response w_i^2/(4G) implicitly (false: plain staggering)")
    max_sweeps: int = _f(30, "int", "sweeps per step before the step is rejected",
                         lambda n: None if n >= 1 else "must be >= 1")
    newton_tolerance: float = _f(1e-8, "", "relative nonlinear residual of the mechanics", _positive)
    mechanics_newton: str = _f("modified", "choice", "mechanics Newton: exact (a new Jacobian every "
                               "iteration) or modified (the LU of the last Jacobian kept while it contracts, "
                               "across the sweeps of a step; same converged answer)", choices=("exact", "modified"))
    newton_max_iterations: int = _f(20, "int", "Newton iterations per mechanics solve",
                                    lambda n: None if n >= 1 else "must be >= 1")
    linear_solver: str = _f("lu", "choice", "linear solver (Krylov options are checked against LU)",
                            choices=("lu", "gmres"))
    species_assembly: str = _f("fast", "choice", "species matrices: fast fixed-pattern assembly with a "
                               "nested-dissection LU, or FiPy's own sweep (same matrices, slower)",
                               choices=("fast", "fipy"))
    mechanics: str = _f("auto", "choice", "auto drops the viscous term when eta/(4G) << dt; "
                        "local-linear replaces the mechanics by phi = 1 + W/(4G)",
                        choices=("auto", "quasi-static", "viscous", "local-linear"))
    species_min: float = _f(-0.5, "", "stop when a species falls below this")
    species_max: float = _f(1.5, "", "stop when a species rises above this")


@dataclasses.dataclass(frozen=True)
class ObservablesConfig:
    """[observables]: raft selector f = 1 + tanh(chi (phi - phi_bar)) and thresholds (model guide §7)."""
    raft_threshold: float = _f(1.1, "", "phi_bar of the raft selector", _positive)
    raft_sharpness: float = _f(50.0, "", "chi of the raft selector", _positive)
    lifespan_threshold: float = _f(0.05, "", "raft lifespan: time with phi_Lo above this", _open_fraction)
    min_raft_fraction: float = _f(0.01, "", "smallest phi_Lo at which the raft viscosity ratio counts for its "
                                  "resolved peak (a ratio of two near-zero integrals below it)", _open_fraction)


@dataclasses.dataclass(frozen=True)
class OutputConfig:
    """[output]: what is written where."""
    directory: str = _f("results", "str", "parent folder; the run writes <directory>/<scene.name>")
    snapshot_times: tuple = _f((), "list:time", "times of field snapshots (npz, VTU, PNG)")
    snapshot_interval: float = _f(0.0, "time", "also a snapshot every this much simulated time (0: none); "
                                  "the frames of the animation", _nonneg)
    animation: bool = _f(True, "bool", "write figures/animation.gif of xi, phi and eta over the snapshots "
                         "(with figures, from 3 snapshots on)")
    figures: bool = _f(True, "bool", "write PNG figures")
    vtu: bool = _f(True, "bool", "write VTU snapshots (meshio)")
    checkpoint_interval: float = _f(600.0, "time", "simulated time between checkpoints", _positive)
    checkpoint_wall_interval: float = _f(60.0, "time", "wall time between checkpoints (also within "
                                         "checkpoint_interval)", _positive)
    log_interval: float = _f(5.0, "", "wall seconds between progress lines", _positive)


SECTIONS = {
    "scene": SceneInfo, "mesh": MeshConfig, "parameters": Physics, "viscosity": ViscosityConfig,
    "ligand": LigandConfig, "initial": InitialConfig, "time": TimeConfig, "solver": SolverConfig,
    "observables": ObservablesConfig, "output": OutputConfig,
}


@dataclasses.dataclass(frozen=True)
class Scene:
    """The frozen configuration of one run (all values in internal units)."""
    scene: SceneInfo = dataclasses.field(default_factory=SceneInfo)
    mesh: MeshConfig = dataclasses.field(default_factory=MeshConfig)
    parameters: Physics = dataclasses.field(default_factory=Physics)
    viscosity: ViscosityConfig = dataclasses.field(default_factory=ViscosityConfig)
    ligand: LigandConfig = dataclasses.field(default_factory=LigandConfig)
    initial: InitialConfig = dataclasses.field(default_factory=InitialConfig)
    time: TimeConfig = dataclasses.field(default_factory=TimeConfig)
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    observables: ObservablesConfig = dataclasses.field(default_factory=ObservablesConfig)
    output: OutputConfig = dataclasses.field(default_factory=OutputConfig)
    source: str = ""

    def mesh_spec(self) -> MeshSpec:
        m = self.mesh
        return MeshSpec(shape=m.shape, radius=m.radius, cell_size=m.cell_size, rim_size=m.rim_size,
                        rim_width=m.rim_width)

    def replace(self, **sections) -> "Scene":
        """A copy with some keys changed: ``scene.replace(time={"end": 10.0})`` (internal units)."""
        data = self.to_dict(units=False)
        for sec, vals in sections.items():
            data.setdefault(sec, {}).update(vals)
        return scene_from_dict(data, source=self.source)

    def to_dict(self, units: bool = True) -> dict:
        """Every value; with ``units`` as strings with their internal units (for provenance)."""
        out = {}
        for name, cls in SECTIONS.items():
            sec = getattr(self, name)
            table = {}
            for fld in dataclasses.fields(cls):
                v = getattr(sec, fld.name)
                kind = fld.metadata["kind"]
                if v is None and units and name == "parameters":
                    v = {"well_compliance": sec.epsilon, "gradient_coefficient": sec.gamma}.get(fld.name)
                if v is None:
                    continue
                if units and kind in INTERNAL:
                    v = format_quantity(v, kind)
                elif units and kind.startswith("list:"):
                    v = [format_quantity(x, kind[5:]) for x in v]
                elif isinstance(v, tuple):
                    v = list(v)
                table[fld.name] = v
            out[name] = table
        return out

    def to_toml(self) -> str:
        """The resolved scene as TOML (every value, with units)."""
        lines = [f"# resolved scene (source: {self.source or 'defaults'})"]
        for name, table in self.to_dict(units=True).items():
            lines.append(f"\n[{name}]")
            for k, v in table.items():
                lines.append(f"{k} = {_toml_value(v)}")
        return "\n".join(lines) + "\n"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


# ---------------------------------------------------------------- loading
def _convert(section: str, fld: dataclasses.Field, value: Any):
    key = f"{section}.{fld.name}"
    md = fld.metadata
    kind = md["kind"]
    try:
        if kind == "str":
            if not isinstance(value, str):
                raise SceneError(f"{key}: expected a string, got {value!r}")
            return value
        if kind == "bool":
            if isinstance(value, np.bool_):
                value = bool(value)
            if not isinstance(value, bool):
                raise SceneError(f"{key}: expected true or false, got {value!r}")
            return value
        if kind == "int":
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise SceneError(f"{key}: expected an integer, got {value!r}")
            return int(value)
        if kind == "choice":
            choices = md["choices"]() if callable(md["choices"]) else md["choices"]
            if value not in choices:
                close = difflib.get_close_matches(str(value), choices, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise SceneError(f"{key}: {value!r} is not one of {', '.join(choices)}{hint}")
            return value
        if kind.startswith("list:"):
            if not isinstance(value, (list, tuple)):
                raise SceneError(f"{key}: expected a list, got {value!r}")
            return tuple(to_internal(v, kind[5:], key) for v in value)
        x = to_internal(value, kind, key)
        if not math.isfinite(x):
            raise SceneError(f"{key}: must be finite, got {value!r}")
        return x
    except UnitError as exc:
        raise SceneError(str(exc)) from None


def _check(section: str, fld: dataclasses.Field, value):
    check = fld.metadata["check"]
    if check is None or value is None:
        return
    kind = fld.metadata["kind"]
    values = value if kind.startswith("list:") else (value,)
    for v in values:
        msg = check(v)
        if msg:
            unit = INTERNAL.get(kind, "")
            shown = f"{v:g} {unit}".strip() if isinstance(v, float) else repr(v)
            raise SceneError(f"{section}.{fld.name}: {msg}, got {shown}")


def _all_keys():
    return [f"{s}.{f.name}" for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)]


#: a key of resolved scenes written by earlier versions: "staggered" (what ``run`` does) is accepted and
#: left out, anything else refused (:func:`scene_from_dict`)
RETIRED_SOLVER_KEY = "scene.solver"


def _retire_solver_key(data: dict) -> dict:
    """``data`` without ``[scene] solver``: "staggered" is what ``fipy-rafts run`` does; another value
    is a :class:`SceneError` (the monolithic baseline runs through ``fipy-rafts compare``)."""
    table = data.get("scene")
    if not isinstance(table, dict) or "solver" not in table:
        return data
    value = table["solver"]
    if value != "staggered":
        raise SceneError(f"{RETIRED_SOLVER_KEY} = {value!r}: `fipy-rafts run` runs the staggered FiPy solver; "
                         "the monolithic FE baseline runs with `fipy-rafts compare` (or "
                         "fipy_rafts.compare.run_monolithic); remove the key")
    log.info("%s = 'staggered' ignored: the run command runs the staggered solver", RETIRED_SOLVER_KEY)
    return {**data, "scene": {k: v for k, v in table.items() if k != "solver"}}


def scene_from_dict(data: dict, source: str = "") -> Scene:
    """Build and validate a :class:`Scene` from a nested dict (TOML layout)."""
    data = _retire_solver_key(data)
    sections = {}
    for sec_name, table in data.items():
        if sec_name not in SECTIONS:
            close = difflib.get_close_matches(sec_name, list(SECTIONS), n=1)
            hint = f" (did you mean [{close[0]}]?)" if close else ""
            raise SceneError(f"[{sec_name}]: unknown section{hint}; sections are {', '.join(SECTIONS)}")
        if not isinstance(table, dict):
            raise SceneError(f"{sec_name}: expected a table [{sec_name}], got {table!r}")
    for sec_name, cls in SECTIONS.items():
        table = dict(data.get(sec_name, {}))
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in table.items():
            if key not in fields:
                close = difflib.get_close_matches(key, list(fields), n=1)
                if not close:
                    close = [k for k in difflib.get_close_matches(key, [k.split(".")[1] for k in _all_keys()], n=1)]
                    close = [k for k in _all_keys() if close and k.endswith("." + close[0])][:1]
                    hint = f" (did you mean {close[0]}?)" if close else ""
                else:
                    hint = f" (did you mean {sec_name}.{close[0]}?)"
                raise SceneError(f"{sec_name}.{key}: unknown key{hint}; keys of [{sec_name}] are "
                                 f"{', '.join(fields)}")
            kwargs[key] = _convert(sec_name, fields[key], value)
        for name, fld in fields.items():
            _check(sec_name, fld, kwargs.get(name, fld.default))
        sections[sec_name] = cls(**kwargs)
    sections["ligand"] = _resolve_pattern_file(sections["ligand"], source)
    scene = Scene(**sections, source=source)
    _cross_checks(scene)
    return scene


def _resolve_pattern_file(lig: LigandConfig, source: str) -> LigandConfig:
    """With ``pattern = "file"``: the pattern file's path made absolute (a relative one is relative to
    the folder of the scene file ``source``, or to the working directory without one), the file checked
    (:func:`_check_pattern_file`) and its content digest recorded; a digest given in the scene (a resolved
    scene.toml) must match the file's content.  Other patterns carry no digest."""
    if lig.pattern != "file":
        return dataclasses.replace(lig, pattern_file_sha256=None) if lig.pattern_file_sha256 else lig
    if not lig.pattern_file:
        raise SceneError("ligand.pattern_file: required when ligand.pattern = 'file'")
    path = Path(lig.pattern_file).expanduser()
    if not path.is_absolute():
        base = Path(source).parent if source else Path.cwd()
        path = (base / path).absolute()
    data = _check_pattern_file(str(path))
    digest = hashlib.sha256(data).hexdigest()
    if lig.pattern_file_sha256 is not None and lig.pattern_file_sha256 != digest:
        raise SceneError(f"ligand.pattern_file: {path}: its content changed since the scene was resolved "
                         f"(sha256 {digest[:12]}, the scene says {lig.pattern_file_sha256[:12]}); restore the file "
                         "or remove ligand.pattern_file_sha256 to run with the new content")
    return dataclasses.replace(lig, pattern_file=str(path), pattern_file_sha256=digest)


def _cross_checks(s: Scene):
    if s.mesh.cell_size >= s.mesh.radius:
        raise SceneError(f"mesh.cell_size: must be smaller than mesh.radius = {s.mesh.radius:g} um, "
                         f"got {s.mesh.cell_size:g} um")
    if s.mesh.rim_size is not None and s.mesh.rim_size >= s.mesh.radius:
        raise SceneError(f"mesh.rim_size: must be smaller than mesh.radius = {s.mesh.radius:g} um")
    if s.initial.xi + s.initial.zeta > 1:
        raise SceneError(f"initial.xi + initial.zeta: must be <= 1, got {s.initial.xi + s.initial.zeta:g}")
    t = s.time
    if not t.dt_min <= t.dt_initial:
        raise SceneError(f"time.dt_initial: must be >= time.dt_min = {t.dt_min:g} s, got {t.dt_initial:g} s")
    if not t.dt_min <= t.dt_max:
        raise SceneError(f"time.dt_max: must be >= time.dt_min = {t.dt_min:g} s, got {t.dt_max:g} s")
    if s.solver.species_min >= s.solver.species_max:
        raise SceneError("solver.species_min: must be below solver.species_max")
    lo, hi = s.solver.species_min, s.solver.species_max
    ic = s.initial
    xi_lo, xi_hi = ic.xi - ic.noise, ic.xi + ic.noise
    if xi_lo < lo or xi_hi > hi:
        raise SceneError(f"initial.noise: xi0 +- noise spans [{xi_lo:g}, {xi_hi:g}], outside the allowed species "
                         f"range [solver.species_min, solver.species_max] = [{lo:g}, {hi:g}]")
    if not lo <= ic.zeta <= hi:
        raise SceneError(f"initial.zeta: {ic.zeta:g} lies outside the allowed species range [{lo:g}, {hi:g}]")
    try:
        cells = s.mesh_spec().expected_cell_count()
    except ValueError as exc:
        raise SceneError(str(exc)) from None
    if cells > MAX_CELLS:
        m = s.mesh
        if m.rim_size is not None and m.rim_size < m.cell_size and \
                dataclasses.replace(s.mesh_spec(), rim_size=None).expected_cell_count() <= MAX_CELLS:
            raise SceneError(f"mesh.rim_size: {m.rim_size:g} um at the rim gives about {cells:.3g} cells, more than "
                             f"the limit of {MAX_CELLS:,}; choose a larger rim size")
        raise SceneError(f"mesh.cell_size: {s.mesh.cell_size:g} um gives about {cells:.3g} cells, more than the "
                         f"limit of {MAX_CELLS:,}; choose a larger cell size")
    for x in s.output.snapshot_times:
        if not 0 <= x <= t.end:
            raise SceneError(f"output.snapshot_times: {x:g} s lies outside [0, time.end = {t.end:g} s]")


def _check_pattern_file(name: str) -> bytes:
    """A ``pattern = "file"`` scene needs a readable .npy of finite, non-negative values, not all zero
    (one per cell; the count is checked against the mesh when the run starts).  Returns the file's bytes."""
    import io
    try:
        data = Path(name).read_bytes()
    except FileNotFoundError:
        raise SceneError(f"ligand.pattern_file: {name}: no such file") from None
    except OSError as exc:
        raise SceneError(f"ligand.pattern_file: {name}: cannot read it ({exc.strerror})") from None
    try:
        values = np.load(io.BytesIO(data), allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise SceneError(f"ligand.pattern_file: {name}: not a readable .npy array ({exc})") from None
    if not isinstance(values, np.ndarray) or values.ndim != 1 or values.dtype.kind not in "iuf":
        raise SceneError(f"ligand.pattern_file: {name}: expected a 1-D numeric array (one value per cell)")
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise SceneError(f"ligand.pattern_file: {name}: values must be finite and >= 0")
    if not np.any(values > 0):
        raise SceneError(f"ligand.pattern_file: {name}: all values are zero (the pattern needs a non-zero mean)")
    return data


def _parse_override(text: str):
    if "=" not in text:
        raise SceneError(f"--set {text!r}: expected section.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if key.count(".") != 1:
        raise SceneError(f"--set {key!r}: expected section.key (e.g. parameters.young_modulus)")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    sec, k = key.split(".")
    return sec, k, value


def load_scene(path, overrides=()) -> Scene:
    """Read a scene TOML file (UTF-8), apply ``overrides`` ("section.key=value"), validate.

    A scene that sets nothing at all (an empty file and no overrides) is refused: it would start an
    hour-long run of every default under the name "unnamed".

    Raises
    ------
    SceneError
        With one line naming the key and what is allowed.
    """
    path = Path(path)
    if isinstance(overrides, str):
        overrides = [overrides]          # one override, not one per character
    if not path.is_file():
        raise SceneError(f"{path}: no such scene file")
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise SceneError(f"{path}: cannot read the scene file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise SceneError(f"{path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at position {exc.start}); "
                         "save the scene file as UTF-8") from None
    text = text.removeprefix("\ufeff")       # a byte-order mark some editors write
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML ({exc})") from None
    for text in overrides:
        sec, k, value = _parse_override(text)
        if (sec, k) == ("ligand", "pattern_file") and isinstance(value, str) and value \
                and not Path(value).expanduser().is_absolute():
            value = str(Path.cwd() / value)        # a path on the command line is relative to where it is typed
        data.setdefault(sec, {})
        if not isinstance(data[sec], dict):
            raise SceneError(f"--set {sec}.{k}: [{sec}] is not a table")
        data[sec][k] = value
    if not data:
        raise SceneError(f"{path}: the scene file is empty; write at least one section, e.g. [scene] with "
                         "name = \"mine\" (every other value has a default: `fipy-rafts show-defaults`; "
                         "examples in runs/)")
    return scene_from_dict(data, source=str(path))


def describe_defaults() -> str:
    """A plain-text table of every key, its default (internal units) and its meaning."""
    lines = []
    for name, cls in SECTIONS.items():
        lines.append(f"[{name}]  {cls.__doc__.split(':', 1)[1].strip() if ':' in cls.__doc__ else ''}")
        for fld in dataclasses.fields(cls):
            kind = fld.metadata["kind"]
            unit = INTERNAL.get(kind, kind[5:] and INTERNAL.get(kind[5:], "")) if kind not in ("str", "int", "bool", "choice") else ""
            d = fld.default
            shown = "(from set)" if d is None else repr(d)
            allowed = fld.metadata["choices"]
            allowed = allowed() if callable(allowed) else allowed
            choices = f" one of {'|'.join(allowed)}" if allowed else ""
            lines.append(f"  {fld.name:28s} {shown:>14s} {unit:14s} {fld.metadata['doc']}{choices}")
    return "\n".join(lines)
