"""Running a scene: the lifecycle initialise → step → observe → write.

:func:`run_scene` dispatches on ``scene.scene.model``: ``"well-mixed"`` runs
the 0D model (:mod:`fipy_rafts.wellmixed`); ``"full"``, ``"species"`` and
``"mechanics"`` build a :class:`Simulation` around the staggered stepper
(:mod:`fipy_rafts.staggered`).  Every run folder (:class:`output.RunDirectory`)
gets the resolved scene, provenance, ``timeseries.csv`` (same columns for
every model), snapshots, a checkpoint and figures.
"""
from __future__ import annotations

import logging
import math
import os
import time

import numpy as np

from .interrupts import Interrupted, deferred_signals, stop_on_signals
from .ligand import make_ligand
from .mechanics import MechanicsSolver
from .mesh import build_mesh, check_memory
from .observables import (TIME_SERIES_COLUMNS, StructureFactor, TimeSeriesSummary, cell_adjacency, free_energy,
                          pattern_observables, state_observables)
from .output import (CheckpointError, CheckpointSchedule, RunDirectory, RunFolderError, TimeSeriesError,
                     TimeSeriesWriter,
                     read_checkpoint, read_snapshot, read_timeseries, write_checkpoint, write_collection,
                     write_snapshot)
from .species import SpeciesSolver, initial_cell_xi
from .stability import GrowthRateLimit, check_rest_state, rest_phi_and_creep_time
from .step_control import StepController, StepStop
from .staggered import StaggeredStepper
from .kinetics import local_stretch_coefficient
from .viscosity import make_law
from .wellmixed import solve_well_mixed

log = logging.getLogger(__name__)

__all__ = ["run_scene", "Simulation", "RunStopped", "SimulationStateError", "STEP_COLUMNS", "RESTART_MAY_CHANGE", "series_summary"]

#: extra time-series columns of spatial runs (solver statistics)
STEP_COLUMNS = ("sweeps", "mechanics_iterations", "rejected", "error_estimate", "wall_time")
#: scene keys that may change between a run and its restart
RESTART_MAY_CHANGE = ("scene.description", "time.end", "output.snapshot_times", "output.snapshot_interval", "output.animation",
                      "output.figures", "output.vtu",
                      "output.checkpoint_interval", "output.checkpoint_wall_interval", "output.log_interval",
                      "output.directory")
#: metadata every checkpoint carries (besides the state arrays)
CHECKPOINT_METADATA = ("t", "dt_prev", "sweeps_total", "next_snapshot", "next_checkpoint", "controller")


class RunStopped(RuntimeError):
    """The run stopped early; the message is the diagnosis, the last good state is saved."""


class SimulationStateError(RuntimeError):
    """A :class:`Simulation` method called out of its lifecycle (``step()`` before ``initialise()`` or
    after ``done``)."""


def snapshot_times(scene) -> list[float]:
    """The run's snapshot times, sorted: ``output.snapshot_times``, every ``output.snapshot_interval``
    (if > 0) and ``time.end``."""
    end, step = scene.time.end, scene.output.snapshot_interval
    times = set(scene.output.snapshot_times) | {end}
    if step > 0:
        times |= {k * step for k in range(1, int(math.floor(end / step * (1 + 1e-12))) + 1)}
    return sorted(t for t in times if t <= end)


def series_summary(series, scene) -> dict:
    """The run summary's scalar observables of a time series (:class:`TimeSeriesSummary` with the
    scene's observable settings and its rest state)."""
    obs = scene.observables
    rest_phi, creep_time = rest_phi_and_creep_time(scene)
    s = TimeSeriesSummary.from_series(series, obs.lifespan_threshold, min_raft_fraction=obs.min_raft_fraction,
                                      rest_phi=rest_phi, creep_time=creep_time,
                                      raft_threshold=obs.raft_threshold).to_dict()
    return {k: v for k, v in s.items() if not isinstance(v, (list, tuple))}


# ------------------------------------------------------------------ well-mixed
def _well_mixed_session(scene, run: RunDirectory, wall0: float) -> dict:
    cpu0 = time.process_time()
    model = scene.scene.model
    extra = _run_well_mixed(scene, run)
    series = read_timeseries(run.timeseries_path)
    summary = {"model": model, **extra, **series_summary(series, scene)}
    if scene.output.figures:
        from .plots import plot_timeseries
        plot_timeseries(run.timeseries_path, run.figures_dir / "timeseries.png", title=scene.scene.name)
    summary["wall_time_s"] = time.perf_counter() - wall0
    summary["cpu_time_s"] = time.process_time() - cpu0
    run.finish(summary["wall_time_s"], "completed", "", summary=summary)
    return summary


def _run_well_mixed(scene, run: RunDirectory) -> dict:
    result = solve_well_mixed(scene)
    law = make_law(scene.viscosity)
    P, ic = scene.parameters, scene.initial
    area = np.array([math.pi * scene.mesh.radius ** 2])
    writer = TimeSeriesWriter(run.timeseries_path, TIME_SERIES_COLUMNS)
    dts = np.diff(result.t, prepend=0.0)
    for i in range(len(result.t)):
        state = {k: getattr(result, k)[i] for k in ("xi", "zeta", "phi", "trC", "Kr", "eta")}
        energy = free_energy(area, state["xi"], state["zeta"], state["phi"], state["trC"],
                             shear_modulus=P.shear_modulus, epsilon=P.epsilon, couplings=P.couplings,
                             initial=(ic.xi, ic.zeta), gradient_energy=0.0)["total"]
        row = state_observables(scene.observables, law, area, state, free_energy=energy)
        row.update(t=result.t[i], dt=dts[i])
        writer.write(row)
    writer.close()
    return {"viscous_mechanics": result.viscous}


# ------------------------------------------------------------------ spatial
class Simulation:
    """A spatial run with a fixed lifecycle: ``initialise()``, then ``step()`` until
    ``done``, each accepted step followed by ``observe()`` and ``write()``; ``finish()``.

    Parameters
    ----------
    scene : Scene
    run : RunDirectory or None
        None: nothing is written (tests, benchmarks).
    mesh : MembraneMesh, optional
    """

    def __init__(self, scene, run: RunDirectory | None = None, mesh=None):
        self.scene = scene
        self.run = run
        self.mesh = mesh
        self.stepper = None
        self.controller = None
        self.t_wall0 = time.perf_counter()
        #: CPU time of this process at the start of the session (``cpu_time_s`` of the summary)
        self.t_cpu0 = time.process_time()
        self._last_log = self.t_wall0
        self.timing = {"species+mechanics": 0.0, "observe": 0.0, "write": 0.0}
        self.rejected_since_last = 0
        self.sweeps_total = 0
        self.last_row = None
        #: fields at the snapshot times, kept in memory when ``capture`` is set (comparisons)
        self.capture = False
        self.captured = {}
        #: pattern observables (raft count, mean raft area, wavelength) at the snapshot times
        self.patterns = {}
        self._pattern_tools = None
        self._adjacency = None
        self.series = []
        #: (state arrays, metadata) of the last accepted, written step (see ``_capture``)
        self._committed = None

    # ---------------------------------------------------------- initialise
    def initialise(self, restart: bool = False):

        sc = self.scene
        P = sc.parameters
        if self.mesh is None:
            self.mesh = build_mesh(sc.mesh_spec())
        mesh = self.mesh
        log.info("mesh: %d cells (cell size %.3g um)", mesh.n_cells, sc.mesh.cell_size)
        self.law = make_law(sc.viscosity)
        self.ligand = make_ligand(sc.ligand, P, mesh.cell_centers, mesh.cell_areas, sc.mesh.radius,
                                  sc.mesh.shape)
        self.species = SpeciesSolver(mesh, P, xi0=sc.initial.xi, zeta0=sc.initial.zeta,
                                     include_zeta=P.include_zeta, linear_solver=sc.solver.linear_solver,
                                     assembly=sc.solver.species_assembly)
        if sc.initial.noise > 0:
            st = self.species.state()
            st["xi"] = initial_cell_xi(sc.initial, mesh.n_cells)
            st.pop("psi_xi", None)
            self.species.set_state(st)
        mode = sc.solver.mechanics
        mechanics = None
        if sc.scene.model == "species":
            mode = "none"
            log.info("species-only scene: no mechanics (phi = 1)")
        elif mode != "local-linear":
            mechanics = MechanicsSolver(mesh, shear_modulus=P.shear_modulus, outer_pressure=P.outer_pressure,
                                        viscosity_law=self.law,
                                        radius=None, tolerance=sc.solver.newton_tolerance,
                                        max_iterations=sc.solver.newton_max_iterations,
                                        jacobian_reuse=sc.solver.mechanics_newton != "exact",
                                        factor_across_steps=True)
        else:
            log.info("local-linear mechanics: phi = 1 + W/(4G), no mechanics solve")
        if mode != "none" and sc.solver.fixed_stress:
            c = [local_stretch_coefficient(w, P.shear_modulus) for w in P.couplings]
            self.species.set_fixed_stress(*c)
            log.info("fixed-stress split: c = %.3g, %.3g MPa", *c)
        if not P.include_zeta:
            log.info("include_zeta = false: zeta frozen at %g, not solved", sc.initial.zeta)
        if self.law.strain_dependent:
            log.info("strain-sensitive viscosity: eta(tr C) evaluated every step")
        self.stepper = StaggeredStepper(
            self.species, mechanics, self.ligand, n_cells=mesh.n_cells, shear_modulus=P.shear_modulus,
            viscosity_reference=self.law.reference, mechanics_mode=mode, coupling=sc.solver.coupling,
            coupling_tolerance=sc.solver.coupling_tolerance, max_sweeps=sc.solver.max_sweeps)
        T = sc.time
        self.growth_limit = None
        limit = None
        if T.adaptive and T.growth_limit > 0:
            self.growth_limit = GrowthRateLimit.from_scene(sc, viscosity=self.law.reference if mode != "none" else 0.0,
                                                           centers=mesh.cell_centers)
            limit = self._growth_dt_limit
            log.info("growth-rate step limit: s_max dt <= %g in cells still in the linear regime",
                     T.growth_limit)
        self.controller = StepController.from_scene(sc, weights=np.tile(mesh.cell_areas, 3), growth_limit=limit)
        log.info("time scheme %s, tolerance %g (%s norm)", T.scheme, T.tolerance, T.error_norm)
        self.dt_prev = None
        self.snapshot_times = snapshot_times(sc)
        self.next_snapshot = 0
        self.checkpoints = CheckpointSchedule(sc.output.checkpoint_interval, sc.output.checkpoint_wall_interval,
                                              next_time=0.0)
        self.scene_text = sc.to_toml()
        columns = TIME_SERIES_COLUMNS + STEP_COLUMNS
        if restart:
            self._restore()
            self._capture()
            try:
                self.writer = TimeSeriesWriter(self.run.timeseries_path, columns, restart_time=self.stepper.t,
                                               complete=True) if self.run else None
            except TimeSeriesError as exc:
                raise RunFolderError(str(exc)) from None
        else:
            self.controller.start(self.stepper.state_vector())
            self.writer = TimeSeriesWriter(self.run.timeseries_path, columns) if self.run else None
            self.observe(0.0, None)
            self.write()
            while self.next_snapshot < len(self.snapshot_times) and self.snapshot_times[self.next_snapshot] <= 0:
                self._snapshot()
                self.next_snapshot += 1
        self.stepper.attach(self.controller)

    # ---------------------------------------------------------- checkpoints
    def _capture(self):
        """Keep the state of the last accepted, written step: everything the rest of the run
        depends on (fields, multistep and accelerator history, the mechanics' kept Jacobian factor
        as its linearisation point and loads, step sizes, counters, schedules).

        Called at the end of :meth:`write`, so :meth:`checkpoint` never sees a step in progress:
        an interrupt anywhere in the next step (or in this one before its row is written)
        checkpoints this state, and the resumed run repeats the lost step exactly.  Without a run
        folder there is nothing to checkpoint and nothing is kept.
        """
        if self.run is None:
            return
        state = {f"species_{k}": np.array(v) for k, v in self.species.state().items()}
        state.update({f"stepper_{k}": np.array(v) for k, v in self.stepper.get_state().items()})
        state.update({f"accelerator_{k}": np.array(v) for k, v in self.stepper.accelerator.state().items()})
        mechanics = self.stepper.mechanics
        if mechanics is not None and hasattr(mechanics, "kept_state"):
            # the modified Newton's factor kept across steps: its linearisation point and loads
            state.update({f"mechanics_kept_{k}": v for k, v in mechanics.kept_state().items()})
        controller = self.controller.get_state()
        arrays = {k: v for k, v in controller.items() if isinstance(v, np.ndarray)}
        state.update({f"controller_{k}": np.array(v) for k, v in arrays.items()})
        meta = {"t": self.t, "dt_prev": self.dt_prev, "sweeps_total": self.sweeps_total,
                "next_snapshot": self.next_snapshot, "snapshot_times": list(self.snapshot_times),
                "next_checkpoint": self.checkpoints.next_time,
                "controller": {k: v for k, v in controller.items() if k not in arrays}}
        self._committed = (state, meta)

    @property
    def committed_time(self) -> float:
        """Time of the state :meth:`checkpoint` writes (the last accepted, written step)."""
        return self._committed[1]["t"] if self._committed is not None else 0.0

    def checkpoint(self):
        """Write the last accepted step's state (:meth:`_capture`) to the run's checkpoint."""
        if self.run is None or self._committed is None:
            return
        state, meta = self._committed
        write_checkpoint(self.run.checkpoint_path, state, scene_toml_text=self.scene_text, metadata=meta,
                         ignore=RESTART_MAY_CHANGE)

    def _checked_checkpoint(self):
        """The run folder's checkpoint, refused (:class:`RunFolderError`) unless it was written for
        this scene and holds finite fields of this mesh's size at a time within the run."""
        try:
            ck = read_checkpoint(self.run.checkpoint_path, self.scene_text, also_ignore=RESTART_MAY_CHANGE)
        except CheckpointError as exc:
            raise RunFolderError(str(exc)) from None
        path = self.run.checkpoint_path
        missing = [k for k in CHECKPOINT_METADATA if k not in ck.metadata]
        missing += [k for k in ("species_xi", "species_zeta", "stepper_t", "stepper_phi") if k not in ck]
        if missing:
            raise RunFolderError(f"{path}: incomplete checkpoint (no {', '.join(missing)})")
        n = self.mesh.n_cells
        for key in ("species_xi", "species_zeta", "stepper_phi"):
            if np.shape(ck[key]) != (n,):
                raise RunFolderError(f"{path}: {key} has shape {np.shape(ck[key])}, the mesh has {n} cells")
        bad = [k for k, v in ck.items() if not np.all(np.isfinite(v))]
        if bad:
            raise RunFolderError(f"{path}: non-finite values in {', '.join(sorted(bad))}")
        floats = [k for k in ("species_xi", "species_zeta", "stepper_phi", "stepper_t")
                  if np.asarray(ck[k]).dtype != np.float64]
        if floats:
            raise RunFolderError(f"{path}: {', '.join(floats)} not stored as float64 (a converted copy?); "
                                 "restart refused")
        lo, hi = self.scene.solver.species_min, self.scene.solver.species_max
        for key in ("species_xi", "species_zeta"):
            v = np.asarray(ck[key])
            if v.min() < lo or v.max() > hi:
                raise RunFolderError(f"{path}: {key} spans [{v.min():.6g}, {v.max():.6g}], outside the species "
                                     f"range [{lo:g}, {hi:g}] a run can reach; restart refused")
        if np.asarray(ck["stepper_phi"]).min() <= 0:
            raise RunFolderError(f"{path}: stepper_phi has values <= 0 (a thickness must be positive); "
                                 "restart refused")
        t = float(ck["stepper_t"])
        if not 0 <= t <= self.scene.time.end:
            raise RunFolderError(f"{path}: checkpoint at t = {t:g} s lies outside [0, time.end = "
                                 f"{self.scene.time.end:g} s]")
        return ck

    def _restore(self):
        ck = self._checked_checkpoint()

        def part(prefix):
            return {k[len(prefix):]: v for k, v in ck.items() if k.startswith(prefix)}

        self.species.set_state(part("species_"))
        self.stepper.set_state(part("stepper_"))
        self.stepper.accelerator.set_state(part("accelerator_"))
        mechanics = self.stepper.mechanics
        if mechanics is not None and hasattr(mechanics, "set_kept_state"):
            mechanics.set_kept_state(part("mechanics_kept_"))
        m = ck.metadata
        controller = part("controller_")
        controller.update(m["controller"])
        self.controller.set_state(controller)
        self.dt_prev = m["dt_prev"]
        self.sweeps_total = m["sweeps_total"]
        same_snapshots = m.get("snapshot_times") == list(self.snapshot_times)
        self.next_snapshot = m["next_snapshot"] if same_snapshots else \
            int(np.searchsorted(self.snapshot_times, self.t + 1e-9, side="right"))
        if not same_snapshots:
            earlier = set(m.get("snapshot_times") or ())
            skipped = [x for x in self.snapshot_times[:self.next_snapshot] if x not in earlier]
            if skipped:
                log.warning("snapshot times %s lie before the checkpoint's t = %.6g s: no snapshot is written "
                            "for them", ", ".join(f"{x:g} s" for x in skipped), self.stepper.t)
        self.checkpoints.next_time = m["next_checkpoint"]
        log.info("restarted from t = %.6g s (%d steps)", self.stepper.t, self.accepted)

    # ---------------------------------------------------------- step
    @property
    def t(self) -> float:
        return self.stepper.t

    @property
    def done(self) -> bool:
        return self.t >= self.scene.time.end * (1 - 1e-12)

    @property
    def accepted(self) -> int:
        return self.controller.accepted

    @property
    def rejected(self) -> int:
        return self.controller.rejected

    @property
    def limited_steps(self) -> int:
        return self.controller.growth_limited

    @property
    def dt(self) -> float:
        """The proposed next step."""
        return self.controller.dt

    def step(self):
        """Take one accepted step (the controller retries rejected ones); raises RunStopped on failure."""

        if self.stepper is None:
            raise SimulationStateError("Simulation.step(): call initialise() first")
        if self.done:
            raise SimulationStateError(f"Simulation.step(): the run is done (t = {self.t:g} s = time.end)")
        T = self.scene.time
        target = self.snapshot_times[self.next_snapshot] if self.next_snapshot < len(self.snapshot_times) else T.end
        t0 = time.perf_counter()
        try:
            outcome = self.controller.advance(self.stepper, min(target, T.end))
        except StepStop as exc:
            self.timing["species+mechanics"] += time.perf_counter() - t0
            self._stop(str(exc))
        self.timing["species+mechanics"] += time.perf_counter() - t0
        return self._account(outcome)

    def _account(self, outcome):
        """The run's counters after one accepted step (:class:`~fipy_rafts.step_control.StepOutcome`)."""
        self.rejected_since_last += outcome.rejected
        self.sweeps_total += outcome.info.sweeps
        self.dt_prev = outcome.dt
        self.last_info = outcome.info
        self.last_err = outcome.error
        return outcome.info

    def _growth_dt_limit(self, stepper) -> float:
        """c/s_max of the committed state (:class:`stability.GrowthRateLimit`)."""
        f = stepper.species_fields()
        return self.growth_limit.dt_limit(f["xi"], f["zeta"], self.species.gradient_norm())

    def _stop(self, message):
        log.error(message)
        if self.run is not None:
            self.checkpoint()
            self.run.finish(time.perf_counter() - self.t_wall0, "stopped", message)
        raise RunStopped(message)

    # ---------------------------------------------------------- observe / write
    def fields(self) -> dict:
        f = self.stepper.species_fields()
        f.update(self.stepper.mechanics_fields())
        f["Kr"] = np.asarray(self.species.kr())
        f["eta"] = np.asarray(self.law.value(f["trC"]))
        f["alpha"] = np.broadcast_to(np.asarray(self.ligand.alpha(self.t), dtype=float), f["xi"].shape).copy()
        return f

    def free_energy(self, fields=None) -> float:
        """The total free energy ∫ ψ dA of the state (elastic + coupling + double well + gradient,
        :func:`~fipy_rafts.observables.free_energy`; the gradient part in the species solver's
        discrete form), MPa·µm²."""
        f = self.fields() if fields is None else fields
        P, ic = self.scene.parameters, self.scene.initial
        return free_energy(self.mesh.cell_areas, f["xi"], f["zeta"], f["phi"], f["trC"],
                           shear_modulus=P.shear_modulus, epsilon=P.epsilon, couplings=P.couplings,
                           initial=(ic.xi, ic.zeta), gradient_energy=self.species.gradient_energy())["total"]

    def observe(self, dt, info):
        t0 = time.perf_counter()
        f = self.fields()
        row = state_observables(self.scene.observables, self.law, self.mesh.cell_areas, f,
                                free_energy=self.free_energy(f), adjacency=self.adjacency)
        row.update(t=self.t, dt=dt, sweeps=info.sweeps if info else 0,
                   mechanics_iterations=info.mechanics_iterations if info else 0,
                   rejected=self.rejected_since_last, error_estimate=getattr(self, "last_err", 0.0),
                   wall_time=time.perf_counter() - self.t_wall0)
        self.rejected_since_last = 0
        self.last_row = row
        self.timing["observe"] += time.perf_counter() - t0
        return row

    def write(self):
        t0 = time.perf_counter()
        if self.writer is not None:
            self.writer.write(self.last_row)
        elif self.capture:
            self.series.append(dict(self.last_row))
        if self.next_snapshot < len(self.snapshot_times) and self.t >= self.snapshot_times[self.next_snapshot] - 1e-9:
            self._snapshot()
            self.next_snapshot += 1
        self._capture()
        if self.checkpoints.due(self.t) or self.done:
            self.checkpoint()
            self.checkpoints.written(self.t)
        now = time.perf_counter()
        if now - self._last_log >= self.scene.output.log_interval or self.done:
            r = self.last_row
            log.info("t = %.6g s (%5.1f%%)  dt = %.3g s  steps %d (+%d rejected, %d growth-limited)  sweeps %s  "
                     "max xi %.3f  max phi %.3f  wall %.1f s", self.t, 100 * self.t / self.scene.time.end, r["dt"],
                     self.accepted, self.rejected, self.limited_steps, r["sweeps"], r["xi_max"], r["phi_max"],
                     now - self.t_wall0)
            self._last_log = now
        self.timing["write"] += time.perf_counter() - t0

    @property
    def adjacency(self):
        """The cells' face adjacency (:func:`~fipy_rafts.observables.cell_adjacency`), built at first use."""
        if self._adjacency is None:
            self._adjacency = cell_adjacency(self.mesh.cell_faces)
        return self._adjacency

    def pattern(self, fields=None) -> dict:
        """Raft count, mean raft area and the dominant wavelength of ξ now
        (:func:`observables.pattern_observables`; the mesh operators are built at the first call)."""
        if self._pattern_tools is None:
            m = self.mesh
            self._pattern_tools = (self.adjacency,
                                   StructureFactor(m.vertices, m.triangles, self.scene.mesh.radius, m.cell_areas))
        f = self.fields() if fields is None else fields
        adjacency, structure = self._pattern_tools
        return pattern_observables(self.mesh.cell_areas, f["xi"], f["phi"], adjacency, structure,
                                   raft_threshold=self.scene.observables.raft_threshold)

    def _snapshot(self):
        f = self.fields()
        if self.scene.mesh.shape == "disk":
            self.patterns[float(self.t)] = self.pattern(f)
        if self.capture:
            self.captured[float(self.t)] = {k: np.array(v) for k, v in f.items()}
        if self.run is None:
            return
        stem = self.run.snapshot_stem(self.t)
        write_snapshot(stem, self.mesh, self.t, f, vtu=self.scene.output.vtu)
        if self.scene.output.vtu:
            write_collection(self.run.snapshots_dir)
        if self.scene.output.figures:
            from .plots import plot_fields
            plot_fields(self.mesh, {"xi": f["xi"], "phi": f["phi"], "eta": f["eta"]},
                        self.run.figures_dir / f"fields_{stem.name}.png", title=f"t = {self.t:.6g} s",
                        units={"xi": "", "phi": "", "eta": "MPa s"})

    # ---------------------------------------------------------- whole run
    def evolve(self):
        """Run to ``time.end``: the stepper's :meth:`~fipy_rafts.staggered.StaggeredStepper.advance` under
        the controller, hitting the snapshot times, observing and writing after every accepted step."""
        if self.done:
            return
        T = self.scene.time
        self._step_started = time.perf_counter()
        try:
            self.stepper.advance(T.end, stop_times=self.snapshot_times[self.next_snapshot:], callback=self._after_step)
        except StepStop as exc:
            self.timing["species+mechanics"] += time.perf_counter() - self._step_started
            self._stop(str(exc))

    def _after_step(self, stepper, outcome):
        self.timing["species+mechanics"] += time.perf_counter() - self._step_started
        info = self._account(outcome)
        self.observe(self.dt_prev, info)
        self.write()
        self._step_started = time.perf_counter()

    def finish(self) -> dict:
        wall = time.perf_counter() - self.t_wall0
        summary = {"model": self.scene.scene.model, "cells": self.mesh.n_cells, "steps": self.accepted,
                   "rejected": self.rejected, "growth_limited_steps": self.limited_steps,
                   "sweeps_per_step": self.sweeps_total / max(self.accepted, 1), "wall_time_s": wall,
                   "cpu_time_s": time.process_time() - self.t_cpu0}
        summary.update({f"time_{k}_s": v for k, v in self.timing.items()})
        if self.stepper is not None:
            summary.update({f"time_{k}_s": v for k, v in self.stepper.timing.items()})
        if self.run is not None:
            self.writer.close()
            series = read_timeseries(self.run.timeseries_path)
            summary.update(series_summary(series, self.scene))
            if self.scene.mesh.shape == "disk":           # snapshots written before a restart
                for path in sorted(self.run.snapshots_dir.glob("t*.npz")):
                    snap = read_snapshot(path)
                    if snap["t"] not in self.patterns:
                        self.patterns[snap["t"]] = self.pattern(snap["fields"])
            for t, values in sorted(self.patterns.items()):
                summary.update({f"{k}@{t:g}s": v for k, v in values.items()})
            if self.scene.output.figures:
                from .plots import animate_snapshots, plot_timeseries
                plot_timeseries(self.run.timeseries_path, self.run.figures_dir / "timeseries.png",
                                title=self.scene.scene.name)
                frames = sorted(self.run.snapshots_dir.glob("t*.npz"))
                if self.scene.output.animation and len(frames) >= 3:
                    animate_snapshots(frames, self.run.figures_dir / "animation.gif", title=self.scene.scene.name)
            self.run.finish(wall, "completed", "", summary=summary)
        return summary


def _record_end(run, wall0, status, message, save_state=None):
    """Checkpoint (``save_state``) and record the session's end; a second SIGINT/SIGTERM waits,
    and a failure here (disk full) is logged, not raised over the original exception."""
    with deferred_signals():
        try:
            if save_state is not None:
                save_state()
        except Exception as exc:            # noqa: BLE001 - the original exception is the one to raise
            log.error("could not write the checkpoint in %s: %s", run.path, exc)
        try:
            run.finish(time.perf_counter() - wall0, status, message)
        except Exception as exc:            # noqa: BLE001
            log.error("could not record the end of the run in %s: %s", run.path, exc)


def _supervised(run, wall0, body, save_state=None, where=lambda: ""):
    """Run ``body()``; on any way out but success record it in the provenance: SIGINT/SIGTERM
    "interrupted" (after ``save_state``), any other exception "failed" (RunStopped records
    "stopped" itself), then re-raise."""
    try:
        return body()
    except RunStopped:
        raise
    except KeyboardInterrupt as exc:
        name = exc.name if isinstance(exc, Interrupted) else "SIGINT"
        _record_end(run, wall0, "interrupted", f"{name}{where()}; resume with --restart", save_state)
        raise
    except BaseException as exc:
        _record_end(run, wall0, "failed", f"{type(exc).__name__}: {exc}", save_state)
        raise


def run_scene(scene, outdir, restart: bool = False, overwrite: bool = False) -> dict:
    """Run ``scene`` and write its results into the folder ``outdir``; returns a summary dict.

    The folder belongs to this run alone while it runs (:meth:`RunDirectory.session`: a second
    run is refused, and so is a new run into a folder with results unless ``overwrite``, which
    clears them).  A refused restart (another scene, a damaged checkpoint) changes nothing.
    SIGINT and SIGTERM stop the run (:mod:`fipy_rafts.interrupts`): the checkpoint of the last
    accepted step is written, the provenance says "interrupted", and :class:`Interrupted` is
    raised; ``restart=True`` then continues exactly where the uninterrupted run would be.

    Raises
    ------
    SceneError
        The scene has no usable rest state (:func:`stability.check_rest_state`); nothing is written.
    RunFolderError
        The folder cannot be used as asked; it is left as it was.
    RunStopped
        The run stopped with a diagnosis (last good state checkpointed).
    """
    wall = time.perf_counter()
    if isinstance(scene, (str, os.PathLike)):
        from .scene import load_scene
        scene = load_scene(scene)            # a path, as load_scene takes
    check_rest_state(scene)
    model = scene.scene.model
    if model == "well-mixed" and restart:
        raise RunFolderError(f"{outdir}: a well-mixed run has no checkpoint to resume; run it again")
    if model != "well-mixed":
        check_memory(scene.mesh_spec())
    mesh = build_mesh(scene.mesh_spec()) if model != "well-mixed" else None
    run = RunDirectory(outdir)
    with stop_on_signals(), run.session(restart=restart, overwrite=overwrite):
        sim, quality, extra = None, {}, {"model": model}
        try:
            if model != "well-mixed":           # (a well-mixed run has no restart: refused above)
                sim = Simulation(scene, run, mesh=mesh)
                sim.initialise(restart=restart)
                quality, extra["solver"] = sim.mesh.quality(), "staggered"
            run.write_provenance(scene.to_toml(), mesh_quality=quality, extra=extra, restart=restart)
        except BaseException:
            # a new run that could not start (an error, or a signal before or between the session's
            # first two files: scene.toml, then provenance.json) leaves nothing behind
            if not restart:
                run.clear()
            raise
        if sim is None:
            return _supervised(run, wall, lambda: _well_mixed_session(scene, run, wall))

        def body():
            sim.evolve()
            return sim.finish()

        return _supervised(run, wall, body, save_state=sim.checkpoint,
                           where=lambda: f" at t = {sim.committed_time:.6g} s (the last step checkpointed)")
