"""Figures and tables of the paper studies (issue 18), from the sweeps' outputs and from the model core.

    python runs/paper/figures.py --model --out runs/paper/figures                 # Figs 1 and 5A (no runs)
    python runs/paper/figures.py results/paper-fig3B --out runs/paper/figures      # one sweep folder
    python runs/paper/figures.py results/paper-* --out runs/paper/figures          # every study given

Each sweep folder (`fipy-rafts sweep runs/paper/<study>.toml`) holds `study.toml`, `summary.csv` and the run
folders. Some figures draw on two studies with the same base scene (the 100 Pa s bars of Fig. 3A and the
weak membrane of Figs 3C-D are Fig. 3B runs; the tau0 runs of Fig. 5B are the calibrated-p_o runs of Fig. 6):
pass both folders. For each study this writes, into --out (default: the sweep folder):

    <study>.png   the figure, drawn as the paper draws it (Agg backend)
    <study>.md    its table (mean ± 95 % CI over the seeds) and one verdict per claim of the paper

and prints the table. Reads only the sweeps' files (fipy_rafts.sweep.read_summary, fipy_rafts.read_timeseries,
fipy_rafts.read_snapshot); missing runs are left out and listed. Cost: a few seconds per study.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import fipy_rafts as fr  # noqa: E402
from fipy_rafts.double_well import double_well_energy  # noqa: E402
from fipy_rafts.observables import raft_selector  # noqa: E402
from fipy_rafts.statistics import mean_confidence_interval  # noqa: E402
from fipy_rafts.stability import rest_phi_and_creep_time  # noqa: E402
from fipy_rafts.sweep import read_summary  # noqa: E402

HERE = Path(__file__).resolve().parent
FIGURES = HERE / "figures"
BASE = HERE / "base.toml"
MPa_s_to_Pa_s = 1e6
TAU0 = 17.35


# ------------------------------------------------------------------ reading a sweep
class Sweep:
    """A sweep folder: its study name and keys, the completed rows and their run folders."""

    def __init__(self, folder):
        self.folder = Path(folder)
        study = tomllib.loads((self.folder / "study.toml").read_text())
        self.name = study["study"]["name"]
        self.all_rows = read_summary(self.folder / "summary.csv")
        self.rows = [r for r in self.all_rows if r.get("status") == "completed"]
        self.failed = [r for r in self.all_rows if r.get("status") != "completed"]
        lead = list(self.all_rows[0]) if self.all_rows else []
        stop = lead.index("seed") if "seed" in lead else len(lead)
        self.keys = [k for k in lead[1:stop] if k != "case"]

    def series(self, row) -> dict:
        return fr.read_timeseries(self.folder / row["folder"] / "timeseries.csv")

    def snapshot(self, row, t: float):
        """The run's snapshot at time t (None without one)."""
        for path in sorted((self.folder / row["folder"] / "snapshots").glob("t*.npz")):
            s = fr.read_snapshot(path)
            if abs(s["t"] - t) < 1e-6:
                return s
        return None

    def scene(self, row):
        return fr.load_scene(self.folder / row["folder"] / "scene.toml")

    def value(self, row, key: str):
        """A scene value of a row: its study column, else the run's resolved scene (internal units)."""
        if row.get(key) is not None:
            return row[key]
        if "_scene" not in row:
            row["_scene"] = self.scene(row)
        section, name = key.split(".")
        return getattr(getattr(row["_scene"], section), name)

    def groups(self, *keys, rows=None) -> dict:
        """Completed rows grouped by the values of ``keys`` (the seeds of one setting together)."""
        out = defaultdict(list)
        for r in self.rows if rows is None else rows:
            out[tuple(r.get(k) for k in keys)].append(r)
        return dict(sorted(out.items(), key=lambda kv: tuple(_sortable(v) for v in kv[0])))


def _sortable(v):
    return (0, v, "") if isinstance(v, float) else (1, 0.0, str(v))


def _values(rows, key):
    return np.array([r[key] if isinstance(r.get(key), float) else math.nan for r in rows], dtype=float)


def _ci(rows, key):
    """(mean, 95 % half width) over the seeds (NaN half width for one seed)."""
    return mean_confidence_interval(_values(rows, key))


def _stat(rows, key, fmt="{:.3g}"):
    """'mean ± 95 % CI' over the seeds, or the value of a single run."""
    m, h = _ci(rows, key)
    if not math.isfinite(m):
        return "—"
    return fmt.format(m) + (f" ± {fmt.format(h)}" if math.isfinite(h) else "")


def _mean(rows, key):
    return _ci(rows, key)[0]


def _markdown(header, body) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in body]
    return "\n".join(lines)


def _verdicts(claims) -> str:
    return "\n".join(f"- {'**yes**' if ok else '**no**' if ok is not None else 'n/a'}: {text} — {detail}"
                     for text, ok, detail in claims)


def _monotone(values, increasing=True):
    v = [x for x in values if math.isfinite(x)]
    if len(v) < 2:
        return None
    d = np.diff(v)
    return bool(np.all(d > 0) if increasing else np.all(d < 0))


def _eta_label(eta_MPa_s):
    return f"η = {eta_MPa_s * MPa_s_to_Pa_s:g} Pa·s"


def _bars(ax, groups, key, xlabels, label=None, offset=0.0, width=0.8, color=None):
    """Bars of the seed means with 95 % CI error bars, one per group."""
    x = np.arange(len(groups)) + offset
    stats = [_ci(rows, key) for rows in groups]
    m = [s[0] for s in stats]
    h = [s[1] if math.isfinite(s[1]) else 0.0 for s in stats]
    ax.bar(x, m, width, yerr=h, capsize=3, label=label, color=color)
    ax.set_xticks(np.arange(len(groups)) + (0 if offset == 0 else 0), xlabels)
    return m


def _seed_mean_series(sw: Sweep, rows, column, t_grid):
    """The seeds' mean of a time-series column on a common time grid (linear interpolation)."""
    curves = []
    for r in rows:
        s = sw.series(r)
        curves.append(np.interp(t_grid, s["t"], s[column], left=np.nan, right=np.nan))
    return np.nanmean(np.array(curves), axis=0) if curves else np.full(t_grid.shape, np.nan)


def _contrast_cell(rows):
    """The raft-to-matrix viscosity ratio η̄_raft/η̄_Ld at the activation time, for every table."""
    return _stat(rows, "raft_matrix_viscosity_ratio_at_activation", "{:.2f}")


CONTRAST_HEADER = "η̄_raft/η̄_Ld at activation"


def _e_label(E):
    return f"{E:g}"


def _combine(main: Sweep, extra: Sweep | None, keep, keys=()) -> list:
    """Completed rows of ``main`` and the rows of ``extra`` that ``keep`` selects (or none without it), each
    with the scene values ``keys`` filled in (from its study columns or its run's scene)."""
    rows = [dict(r) for r in main.rows]
    if extra is not None:
        rows += [dict(r, _sweep=extra) for r in extra.rows if keep(extra, r)]
    for r in rows:
        for k in keys:
            r[k] = _sweep_of(r, main).value(r, k)
    return rows


def _sweep_of(row, default: Sweep) -> Sweep:
    return row.get("_sweep", default)


# ------------------------------------------------------------------ Fig. 3B and Fig. 4
def fig3B(sw: Sweep, out: Path, others):
    by_E = sw.groups("parameters.young_modulus")
    moduli = [k[0] for k in by_E]
    groups = list(by_E.values())
    body = [[_e_label(E), len(rows), _stat(rows, "activation_time", "{:.0f}"),
             _stat(rows, "raft_duration_longest", "{:.0f}"), _stat(rows, "raft_duration_total", "{:.0f}"),
             _stat(rows, "raft_first_time", "{:.0f}"), _stat(rows, "raft_lifespan_end", "{:.0f}"),
             _stat(rows, "max_phi_after_creep", "{:.3f}"), _contrast_cell(rows)]
            for E, rows in zip(moduli, groups)]
    header = ["E [MPa]", "seeds", "activation [s]", "longest raft interval (max φ > φ̄) [s]",
              "total raft time [s]", "rafts first [s]", "φ_Lo last > 0.05 [s]", "max φ", CONTRAST_HEADER]
    table = _markdown(header, body)

    # Fig. 4: the GPCR-rich and MRP-rich domains over time, and the maps of xi
    times = (300.0, 430.0, 600.0, 800.0, 1200.0)
    dom = [[_e_label(E)] + [f"{_at(sw, rows, 'xi_rich_domains', t):.1f} / {_at(sw, rows, 'zeta_rich_domains', t):.1f}"
                            for t in times] for E, rows in zip(moduli, groups)]
    share = [[_e_label(E)] + [f"{_at(sw, rows, 'raft_xi_rich_fraction', t):.2f} / "
                              f"{_at(sw, rows, 'raft_zeta_rich_fraction', t):.2f}" for t in times]
             for E, rows in zip(moduli, groups)]
    area = {E: [_at(sw, rows, "xi_rich_area_fraction", t) for t in times] for E, rows in zip(moduli, groups)}
    table += ("\n\nGPCR-rich / MRP-rich domains (ξ > 0.5 / ζ > 0.5, connected components; mean over the seeds):\n\n"
              + _markdown(["E [MPa]"] + [f"{t:g} s" for t in times], dom)
              + "\n\nShare of the raft area (selector-weighted) that is GPCR-rich / MRP-rich:\n\n"
              + _markdown(["E [MPa]"] + [f"{t:g} s" for t in times], share)
              + "\n\nArea fraction GPCR-rich (ξ > 0.5):\n\n"
              + _markdown(["E [MPa]"] + [f"{t:g} s" for t in times],
                          [[_e_label(E)] + [f"{v:.3f}" for v in area[E]] for E in moduli]))

    fig = plt.figure(figsize=(12, 7.5), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[1, 1.3])
    axes = top.subplots(1, 3)
    labels = [f"{E:g}" for E in moduli]
    _bars(axes[0], groups, "activation_time", labels)
    axes[0].axhline(430, color="k", ls=":", lw=1, label="paper, soft: ≈ 430 s")
    axes[0].set(xlabel="E [MPa]", ylabel="GPCR activation [s]", title="3B: activation (peak of mean ξ)")
    axes[0].legend(fontsize=7)
    lo = [_ci(rows, "activation_time")[0] for rows in groups]
    axes[0].set_ylim(min(v for v in lo if math.isfinite(v)) - 60 if any(map(math.isfinite, lo)) else 0, None)
    _bars(axes[1], groups, "raft_duration_longest", labels)
    axes[1].plot([0, len(groups) - 1], [10, 100], "k:", lw=1, label="paper: ≈ 10 s soft → ≈ 100 s stiff")
    axes[1].set(xlabel="E [MPa]", ylabel="longest raft interval [s]", title="3B: raft duration (max φ > φ̄)",
                yscale="log")
    axes[1].legend(fontsize=7)
    t_grid = np.linspace(0, 1800, 361)
    for E, rows in zip(moduli, groups):
        axes[2].plot(t_grid, _seed_mean_series(sw, rows, "phi_Lo", t_grid), label=f"E = {E:g} MPa")
    axes[2].axvline(800, color="k", ls=":", lw=1)
    axes[2].set(xlabel="t [s]", ylabel="φ_Lo (seed mean)", title="ordered fraction over time")
    axes[2].legend(fontsize=7)
    _maps(bottom, sw, by_E, (2.0, 5.0, 13.0), times, "xi", "ξ", vmin=0.0, vmax=1.0)

    E_soft, E_stiff = moduli[0], moduli[-1]
    soft, stiff = groups[0], groups[-1]
    act = [_mean(rows, "activation_time") for rows in groups]
    dur = [_mean(rows, "raft_duration_longest") for rows in groups]
    end_soft = _mean(soft, "raft_lifespan_end")
    claims = [
        ("activation ≈ 430 s on the soft membrane (± 20 s)", abs(act[0] - 430) <= 20,
         f"{act[0]:.0f} s at {E_soft:g} MPa"),
        ("stiffer → later activation", _monotone(act), ", ".join(f"{a:.0f}" for a in act)),
        ("raft duration ≈ 10 s on the soft membrane (1-30 s)", 1 <= dur[0] <= 30 if math.isfinite(dur[0]) else None,
         f"longest interval {dur[0]:.0f} s at {E_soft:g} MPa"),
        ("stiff raft duration up to ≈ 100 s (50-200 s)", 50 <= dur[-1] <= 200 if math.isfinite(dur[-1]) else None,
         f"{dur[-1]:.0f} s at {E_stiff:g} MPa (the run ends at {_mean(stiff, 't_end'):.0f} s)"),
        ("stiffer → longer raft duration", _monotone(dur), ", ".join(f"{d:.0f}" for d in dur)),
        ("soft ordered domains nearly gone by 800 s (φ_Lo last above 0.05 by 800 s)",
         end_soft <= 800 if math.isfinite(end_soft) else None, f"{end_soft:.0f} s at {E_soft:g} MPa"),
        ("Fig. 4: islands more persistent on stiffer membranes (area ξ > 0.5 at 800 s grows with E)",
         _monotone([area[E][3] for E in moduli]), ", ".join(f"{E:g}: {area[E][3]:.3f}" for E in moduli)),
    ]
    return fig, table, claims


def _at(sw: Sweep, rows, column, t):
    """Seed mean of a time-series column at time t."""
    vals = []
    for r in rows:
        s = _sweep_of(r, sw).series(r)
        if s["t"][0] <= t <= s["t"][-1]:
            vals.append(float(np.interp(t, s["t"], s[column])))
    return float(np.mean(vals)) if vals else math.nan


def _maps(fig, sw: Sweep, groups: dict, which, times, field, label, vmin=None, vmax=None, seed=1.0):
    """A grid of maps of one field: rows the settings in ``which`` (first key of ``groups``), columns the times."""
    keys = [k for k in groups if k[0] in which]
    if not keys:
        return
    axes = fig.subplots(len(keys), len(times), squeeze=False)
    image = None
    for i, k in enumerate(keys):
        rows = [r for r in groups[k] if r.get("seed") == seed] or groups[k][:1]
        for j, t in enumerate(times):
            ax = axes[i, j]
            ax.set_axis_off()
            snap = _sweep_of(rows[0], sw).snapshot(rows[0], t)
            if snap is None:
                continue
            image = ax.tripcolor(*snap["vertices"].T, snap["triangles"], facecolors=snap["fields"][field],
                                 vmin=vmin, vmax=vmax, cmap="viridis")
            ax.set_aspect("equal")
            if i == 0:
                ax.set_title(f"t = {t:g} s", fontsize=8)
            if j == 0:
                ax.text(-0.1, 0.5, f"E = {k[0]:g} MPa", transform=ax.transAxes, rotation=90, va="center", fontsize=8)
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.6, label=f"{label} (seed {seed:g})")


# ------------------------------------------------------------------ Fig. 3A
def fig3A(sw: Sweep, out: Path, others):
    weak = others.get("paper-fig3B")
    rows = _combine(sw, weak, lambda s, r: True, keys=("viscosity.eta0", "parameters.young_modulus"))
    groups = defaultdict(list)
    for r in rows:
        groups[(r["viscosity.eta0"], r["parameters.young_modulus"])].append(r)
    etas = sorted({k[0] for k in groups})
    moduli = sorted({k[1] for k in groups})
    body = []
    for eta in etas:
        for E in moduli:
            g = groups.get((eta, E), [])
            m, h = _ci(g, "max_phi_after_creep")
            body.append([_eta_label(eta), _e_label(E), len(g),
                         f"{m - 1:.3f}" + (f" ± {h:.3f}" if math.isfinite(h) else ""),
                         _stat(g, "max_thickening", "{:.3f}"), _stat(g, "max_phi_after_creep_time", "{:.0f}"),
                         _contrast_cell(g)])
    table = _markdown(["viscosity", "E [MPa]", "seeds", "max φ − 1", "max φ/φ_rest − 1", "t(max φ) [s]",
                       CONTRAST_HEADER], body)
    fig, ax = plt.subplots(1, 1, figsize=(7, 4), layout="constrained")
    width = 0.8 / max(len(etas), 1)
    for i, eta in enumerate(etas):
        g = [groups.get((eta, E), []) for E in moduli]
        x = np.arange(len(moduli)) + (i - (len(etas) - 1) / 2) * width
        st = [_ci(rows, "max_phi_after_creep") for rows in g]
        ax.bar(x, [s[0] for s in st], width, yerr=[s[1] if math.isfinite(s[1]) else 0 for s in st], capsize=3,
               label=_eta_label(eta))
    ax.axhspan(1.2, 1.5, color="k", alpha=0.08, label="paper: φ − 1 of 20–50 %")
    ax.set_xticks(np.arange(len(moduli)), [f"{E:g}" for E in moduli])
    ax.set(xlabel="E [MPa]", ylabel="max φ (after the initial creep)", title="3A: thickness stretch", ylim=(1.0, None))
    ax.legend(fontsize=7)
    claims = []
    means = {k: _mean(g, "max_phi_after_creep") - 1 for k, g in groups.items()}
    vals = [v for v in means.values() if math.isfinite(v)]
    claims.append(("φ − 1 about 20–50 % (0.17–0.53 at every E and η)",
                   all(0.17 <= v <= 0.53 for v in vals) if vals else None,
                   f"from {min(vals):.3f} to {max(vals):.3f}" if vals else "no runs"))
    for eta in etas:
        seq = [means.get((eta, E), math.nan) for E in moduli]
        claims.append((f"max φ grows with E at {_eta_label(eta)}", _monotone(seq),
                       ", ".join(f"{E:g} MPa: {1 + v:.3f}" for E, v in zip(moduli, seq))))
    worst = 0.0
    for E in moduli:
        v = [1 + means[(eta, E)] for eta in etas if math.isfinite(means.get((eta, E), math.nan))]
        if len(v) > 1:
            worst = max(worst, (max(v) - min(v)) / min(v))
    paired = _paired_spread(groups, etas, moduli)
    claims.append(("weak viscosities (1e-3–1e5 Pa·s) barely matter: max φ within 2 % across η at each E",
                   worst <= 0.02 if len(etas) > 1 else None, f"largest relative difference {worst:.4f}; per seed "
                   "(the seeds every η ran), largest spread across η: "
                   + ", ".join(f"{E:g} MPa: {paired[E]:.4f}" for E in moduli if math.isfinite(paired[E]))))
    return fig, table, claims


def _paired_spread(groups, etas, moduli):
    """Per E, the largest (max − min)/min of max φ across the viscosities over the seeds that every
    viscosity ran (a paired comparison: the same ligand pattern at each η)."""
    out = {}
    for E in moduli:
        by_seed = [{r.get("seed"): r.get("max_phi_after_creep") for r in groups.get((eta, E), [])} for eta in etas]
        seeds = set.intersection(*(set(d) for d in by_seed)) if by_seed else set()
        spreads = []
        for seed in seeds:
            v = [d[seed] for d in by_seed]
            if all(isinstance(x, float) and math.isfinite(x) for x in v):
                spreads.append((max(v) - min(v)) / min(v))
        out[E] = max(spreads) if spreads else math.nan
    return out


# ------------------------------------------------------------------ Figs 3C-D
def fig3CD(sw: Sweep, out: Path, others):
    weak = others.get("paper-fig3B")
    rows = _combine(sw, weak, lambda s, r: abs(s.value(r, "parameters.young_modulus") - 5.0) < 1e-9,
                    keys=("viscosity.eta0",))
    by_eta = defaultdict(list)
    whole_run = set()
    for r in rows:
        r = _thickening_over_the_run(r)
        if r.get("_whole_run"):
            whole_run.add(r["viscosity.eta0"])
        by_eta[r["viscosity.eta0"]].append(r)
    etas = sorted(by_eta)
    body = [[_eta_label(e) + (" (†)" if e in whole_run else ""), len(by_eta[e]),
             _stat(by_eta[e], "activation_time", "{:.0f}"),
             _stat(by_eta[e], "max_phi_after_creep", "{:.3f}"), _stat(by_eta[e], "max_phi_after_creep_time", "{:.0f}"),
             _stat(by_eta[e], "raft_duration_longest", "{:.0f}"), f"{_at(sw, by_eta[e], 'phi_max', 3600.0):.3f}",
             _contrast_cell(by_eta[e])] for e in etas]
    table = _markdown(["case", "seeds", "activation [s]", "max φ", "t(max φ) [s]", "longest raft interval [s]",
                       "max φ at 3600 s", CONTRAST_HEADER], body)
    if whole_run:
        table += ("\n\n(†) the membrane's creep under the outer pressure outlasts the run (creep time "
                  "η/G beyond its end), so there is no 'after the creep': max φ and its time are over the whole run.")
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), layout="constrained")
    t_grid = np.linspace(0, 3600, 721)
    for e in etas:
        g = by_eta[e]
        axes[0].plot(t_grid, _mean_series_any(sw, g, "xi_mean", t_grid), label=_eta_label(e))
        axes[1].plot(t_grid, _mean_series_any(sw, g, "phi_max", t_grid), label=_eta_label(e))
    axes[0].set(xlabel="t [s]", ylabel="mean ξ", title="3C: GPCR activity")
    axes[1].set(xlabel="t [s]", ylabel="max φ", title="3C: thickening")
    axes[0].legend(fontsize=7)
    x = np.arange(len(etas))
    st = [_ci(by_eta[e], "max_phi_after_creep") for e in etas]
    axes[2].bar(x - 0.2, [s[0] - 1 for s in st], 0.4, yerr=[s[1] if math.isfinite(s[1]) else 0 for s in st],
                capsize=3, label="max φ − 1")
    ax2 = axes[2].twinx()
    du = [_ci(by_eta[e], "raft_duration_longest") for e in etas]
    ax2.bar(x + 0.2, [s[0] for s in du], 0.4, yerr=[s[1] if math.isfinite(s[1]) else 0 for s in du], capsize=3,
            color="C1", label="raft persistence [s]")
    axes[2].set_xticks(x, [f"{e * MPa_s_to_Pa_s:g}" for e in etas])
    axes[2].set(xlabel="η [Pa·s]", ylabel="max φ − 1", title="3D: thickening and raft persistence")
    ax2.set_ylabel("longest raft interval [s]")
    act = [_mean(by_eta[e], "activation_time") for e in etas]
    mx = [_mean(by_eta[e], "max_phi_after_creep") for e in etas]
    late = [_at(sw, by_eta[e], "phi_max", 3600.0) for e in etas]
    tmax = [_mean(by_eta[e], "max_phi_after_creep_time") for e in etas]
    claims = [
        ("the same GPCR kinetics (activation within 5 % of the weak membrane's)",
         all(abs(a - act[0]) <= 0.05 * act[0] for a in act), ", ".join(f"{a:.0f} s" for a in act)),
        ("tough → weaker thickening (max φ falls with η)", _monotone(mx, increasing=False),
         ", ".join(f"{m:.3f}" for m in mx)),
        ("tough → slower thickening (later max φ)", _monotone(tmax), ", ".join(f"{t:.0f} s" for t in tmax)),
        ("tough → slow relaxation after the GPCRs decay (max φ at 3600 s grows with η)", _monotone(late),
         ", ".join(f"{v:.3f}" for v in late)),
    ]
    return fig, table, claims


def _thickening_over_the_run(row):
    """The row with max φ after the initial creep, or, where the creep outlasts the run (a tough
    membrane: no time after it), max φ over the whole run, marked ``_whole_run``."""
    after = row.get("max_phi_after_creep")
    if isinstance(after, float) and math.isfinite(after):
        return row
    row = dict(row, max_phi_after_creep=row.get("max_phi"), max_phi_after_creep_time=row.get("max_phi_time"))
    row["_whole_run"] = True
    return row


def _mean_series_any(sw, rows, column, t_grid):
    curves = []
    for r in rows:
        s = _sweep_of(r, sw).series(r)
        curves.append(np.interp(t_grid, s["t"], s[column], left=np.nan, right=np.nan))
    return np.nanmean(np.array(curves), axis=0) if curves else np.full(t_grid.shape, np.nan)


# ------------------------------------------------------------------ Fig. 5B
def fig5B(sw: Sweep, out: Path, others):
    tau0_runs = others.get("paper-fig6")
    p_base = fr.load_scene(BASE).parameters.outer_pressure
    rows = _combine(sw, tau0_runs, lambda s, r: abs(s.value(r, "parameters.outer_pressure") - p_base) < 1e-9,
                    keys=("viscosity.tau",))
    by_tau = defaultdict(list)
    for r in rows:
        by_tau[r["viscosity.tau"]].append(r)
    taus = sorted(by_tau)
    body = [[f"{t:g} ({t / TAU0:.2f} τ0)", len(by_tau[t]), _stat(by_tau[t], "activation_time", "{:.0f}"),
             _stat(by_tau[t], "raft_viscosity_ratio_at_activation", "{:.2f}"),
             _stat(by_tau[t], "raft_viscosity_ratio_resolved", "{:.2f}"),
             _stat(by_tau[t], "raft_viscosity_ratio_resolved_time", "{:.0f}"),
             _stat(by_tau[t], "max_phi_after_creep", "{:.3f}"), _contrast_cell(by_tau[t])] for t in taus]
    table = _markdown(["τ", "seeds", "activation [s]", "η̄_raft/η0 at activation", "peak η̄_raft/η0 (φ_Lo ≥ 0.01)",
                       "its time [s]", "max φ", CONTRAST_HEADER], body)
    at = [_mean(by_tau[t], "raft_viscosity_ratio_at_activation") for t in taus]
    own = sorted({sw.value(r, "viscosity.tau") for r in sw.rows})          # the study's three τ (τ0: Fig. 6 runs)
    at_own = [_mean(by_tau[t], "raft_viscosity_ratio_at_activation") for t in own]
    # η is linear in τ at a fixed strain: η̄/η0 = K̄ + τ S; a line through the points tests it
    slope, icpt = np.polyfit(taus, at, 1) if len(taus) > 1 else (math.nan, math.nan)
    table += (f"\n\nLine through the activation-time ratios: η̄_raft/η0 = {icpt:.3f} + {slope:.4f} τ "
              f"(S = {slope:.4f}: 4× needs τ = {(4 - icpt) / slope:.1f}, 10× needs τ = {(10 - icpt) / slope:.1f}).")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
    t_grid = np.linspace(0, 1800, 361)
    for t in taus:
        g = by_tau[t]
        curve = _mean_series_any(sw, g, "raft_viscosity_ratio", t_grid)
        lo = _mean_series_any(sw, g, "phi_Lo", t_grid)
        axes[0].plot(t_grid, np.where(lo >= 0.01, curve, np.nan), label=f"τ = {t:g}")
    act_t = np.nanmean([_mean(by_tau[t], "activation_time") for t in taus])
    axes[0].axvline(act_t, color="k", ls=":", lw=1, label="activation")
    for y in (4, 10):
        axes[0].axhline(y, color="k", ls="--", lw=0.7)
    axes[0].set(xlabel="t [s]", ylabel="η̄_raft/η0 (where φ_Lo ≥ 0.01)", title="5B: raft viscosity over time")
    axes[0].legend(fontsize=7)
    st = [_ci(by_tau[t], "raft_viscosity_ratio_at_activation") for t in taus]
    axes[1].errorbar(taus, [s[0] for s in st], yerr=[s[1] if math.isfinite(s[1]) else 0 for s in st], fmt="o",
                     capsize=3, label="at the activation time")
    if math.isfinite(slope):
        tt = np.linspace(0, max(taus) * 1.1, 50)
        axes[1].plot(tt, icpt + slope * tt, "k:", lw=1, label="line K̄ + τ S")
    axes[1].axhspan(4, 10, color="k", alpha=0.08, label="paper: 4× → 10×")
    axes[1].set(xlabel="τ", ylabel="η̄_raft/η0 at activation", title="5B: at the moment of maximum activity")
    axes[1].legend(fontsize=7)
    claims = [
        ("≈ 4× at the smallest of the three τ (3–5)", 3 <= at_own[0] <= 5 if math.isfinite(at_own[0]) else None,
         f"{at_own[0]:.2f} at τ = {own[0]:g}"),
        ("≈ 10× at the largest of the three τ (8–12)", 8 <= at_own[-1] <= 12 if math.isfinite(at_own[-1]) else None,
         f"{at_own[-1]:.2f} at τ = {own[-1]:g}"),
        ("grows with τ (τ0 included)", _monotone(at), ", ".join(f"{t:g}: {a:.2f}" for t, a in zip(taus, at))),
        ("rafts more viscous than the matrix at activation (η̄_raft/η̄_Ld > 1 at every τ)",
         all(_mean(by_tau[t], "raft_matrix_viscosity_ratio_at_activation") > 1 for t in taus),
         ", ".join(f"{_mean(by_tau[t], 'raft_matrix_viscosity_ratio_at_activation'):.2f}" for t in taus)),
    ]
    return fig, table, claims


# ------------------------------------------------------------------ Fig. 6
def fig6(sw: Sweep, out: Path, others):
    by_p = sw.groups("parameters.outer_pressure")
    ps = [k[0] for k in by_p]
    groups = list(by_p.values())
    body = [[f"{p:g}", len(g), _stat(g, "raft_viscosity_ratio_at_activation", "{:.2f}"),
             _stat(g, "raft_viscosity_ratio_resolved", "{:.2f}"), _stat(g, "max_phi_after_creep", "{:.3f}"),
             _stat(g, "max_thickening", "{:.3f}"), _stat(g, "peak_phi_Lo", "{:.3f}"), _contrast_cell(g)]
            for p, g in zip(ps, groups)]
    table = _markdown(["p_o [MPa]", "seeds", "η̄_raft/η0 at activation", "peak η̄_raft/η0 (φ_Lo ≥ 0.01)", "max φ",
                       "max φ/φ_rest − 1", "peak φ_Lo", CONTRAST_HEADER], body)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), layout="constrained")
    for ax, key, label in zip(axes, ("raft_viscosity_ratio_at_activation", "max_phi_after_creep", "peak_phi_Lo"),
                              ("η̄_raft/η0 at activation", "max φ", "peak φ_Lo")):
        st = [_ci(g, key) for g in groups]
        ax.errorbar(ps, [s[0] for s in st], yerr=[s[1] if math.isfinite(s[1]) else 0 for s in st], fmt="o-",
                    capsize=3)
        ax.set(xlabel="p_o [MPa]", ylabel=label)
    axes[0].set_title("6: raft viscosity")
    axes[1].set_title("6: thickening")
    axes[2].set_title("6: ordered fraction")
    claims = []
    for key, label in (("raft_viscosity_ratio_at_activation", "η̄_raft/η0 at activation"),
                       ("max_phi_after_creep", "max φ"), ("peak_phi_Lo", "peak φ_Lo")):
        seq = [_mean(g, key) for g in groups]
        claims.append((f"{label} falls as p_o grows", _monotone(seq, increasing=False),
                       ", ".join(f"{v:.3g}" for v in seq)))
    return fig, table, claims


# ------------------------------------------------------------------ Fig. 7
def disordered_viscosity_ratio(scene) -> float:
    """η/η0 of the disordered state: the homogeneous rest membrane under the scene's p_o (no rafts)."""
    rest_phi, _ = rest_phi_and_creep_time(scene)
    J0 = 1.0 / rest_phi
    law = fr.make_law(scene.viscosity)
    return float(law.value(2 * J0 + J0 ** -2)) / law.reference


def fig7(sw: Sweep, out: Path, others):
    rows = []
    for r in sw.rows:
        rest = disordered_viscosity_ratio(sw.scene(r))
        r = dict(r, **{"ligand.amount_ratio": sw.value(r, "ligand.amount_ratio")})
        rows.append(dict(r, phi_Ld=1 - r["peak_phi_Lo"], ratio_vs_disordered=r["membrane_viscosity_ratio_at_peak_phi_Lo"]
                         / rest, rest_ratio=rest))
    rows.sort(key=lambda r: r["phi_Ld"])
    body = [[r.get("case", ""), f"{r['ligand.amount_ratio']:g}", f"{r['seed']:g}", f"{r['phi_Ld']:.2f}",
             f"{r['ratio_vs_disordered']:.2f}", f"{r['raft_viscosity_ratio_resolved']:.2f}",
             f"{r['raft_matrix_viscosity_ratio_resolved']:.2f}"] for r in rows]
    table = _markdown(["pattern", "Q_L/Q", "seed", "φ_Ld = 1 − peak φ_Lo", "⟨η⟩/η_Ld at peak φ_Lo",
                       "peak η̄_raft/η0", "peak η̄_raft/η̄_Ld"], body)
    table += ("\n\n⟨η⟩/η_Ld: the membrane's mean viscosity at the peak of φ_Lo over that of the disordered state "
              "(the homogeneous rest membrane under p_o, η/η0 = "
              f"{rows[0]['rest_ratio']:.3f})." if rows else "")
    fig = plt.figure(figsize=(13, 4.2), layout="constrained")
    left, right = fig.subfigures(1, 2, width_ratios=[1, 1.4])
    ax = left.subplots()
    for case in sorted({r.get("case", "") for r in rows}):
        sel = [r for r in rows if r.get("case", "") == case]
        ax.plot([r["phi_Ld"] for r in sel], [r["ratio_vs_disordered"] for r in sel], "o", label=case)
    ax.axhline(2.1, color="k", ls="--", lw=0.8, label="Wu et al.: up to 2.1×")
    ax.axhline(2.0, color="k", ls=":", lw=0.8, label="paper: ≈ 2×")
    ax.axvspan(0.5, 1.0, color="k", alpha=0.06, label="paper's range 0.5 ≤ φ_Ld < 1")
    ax.set(xlabel="φ_Ld", ylabel="⟨η⟩ / η_Ld", title="7: viscosity against the disordered state", xlim=(0, 1.02))
    ax.legend(fontsize=7)
    if rows:
        most = rows[0]                    # the most ordered run: its maps of φ_Ld and η
        snap = _nearest_snapshot(sw, most, most["peak_phi_Lo_time"])
        if snap is not None:
            axes = right.subplots(1, 2)
            f = raft_selector(snap["fields"]["phi"])
            for a, values, label in ((axes[0], 1 - f / 2, "local φ_Ld = 1 − f/2"),
                                     (axes[1], snap["fields"]["eta"] * MPa_s_to_Pa_s, "η [Pa·s]")):
                im = a.tripcolor(*snap["vertices"].T, snap["triangles"], facecolors=values, cmap="viridis")
                a.set_aspect("equal")
                a.set_axis_off()
                a.set_title(f"{label}, t = {snap['t']:g} s", fontsize=8)
                right.colorbar(im, ax=a, shrink=0.7)
    inside = [r for r in rows if 0.5 <= r["phi_Ld"] < 1.0]
    rho = _spearman(rows)
    most_ordered = rows[0]["ratio_vs_disordered"] if rows else math.nan
    claims = [
        ("the runs span 0.5 ≤ φ_Ld < 1", bool(inside) and min(r["phi_Ld"] for r in rows) <= 0.55 and
         max(r["phi_Ld"] for r in rows) >= 0.9, f"φ_Ld from {min(r['phi_Ld'] for r in rows):.2f} to "
         f"{max(r['phi_Ld'] for r in rows):.2f}" if rows else "no runs"),
        ("the ratio rises about two-fold from mostly disordered to mostly ordered (1.6–2.5 at the smallest φ_Ld)",
         1.6 <= most_ordered <= 2.5 if math.isfinite(most_ordered) else None,
         f"{most_ordered:.2f} at φ_Ld = {rows[0]['phi_Ld']:.2f}" if rows else "no runs"),
        ("the ratio grows as φ_Ld falls (Spearman ρ < −0.8)", rho < -0.8 if math.isfinite(rho) else None,
         f"ρ = {rho:.2f} over {len(rows)} runs" if math.isfinite(rho) else "fewer than 3 runs"),
        ("rafts more viscous than the matrix (peak η̄_raft/η̄_Ld > 1 in every run with rafts)",
         all(r["raft_matrix_viscosity_ratio_resolved"] > 1 for r in rows if math.isfinite(r["raft_matrix_viscosity_ratio_resolved"])),
         ", ".join(f"{r['raft_matrix_viscosity_ratio_resolved']:.2f}" for r in rows[:3]) + " … (most ordered first)"),
    ]
    return fig, table, claims


def _spearman(rows) -> float:
    """Spearman's rank correlation of the viscosity ratio with φ_Ld (NaN for fewer than 3 runs)."""
    if len(rows) < 3:
        return math.nan
    from scipy.stats import spearmanr
    return float(spearmanr([r["phi_Ld"] for r in rows], [r["ratio_vs_disordered"] for r in rows]).statistic)


def _nearest_snapshot(sw, row, t):
    best, dist = None, math.inf
    for path in sorted((sw.folder / row["folder"] / "snapshots").glob("t*.npz")):
        s = fr.read_snapshot(path)
        if abs(s["t"] - t) < dist:
            best, dist = s, abs(s["t"] - t)
    return best


# ------------------------------------------------------------------ Figs 1 and 5A from the model core
def fig1(out: Path, dpi: int = 90):
    """The double well of GPCR tilted by the coupling: f(n) − w (φ − 1)(n − n0) for a few φ (base.toml, E = 5 MPa)."""
    scene = fr.load_scene(BASE)
    P = scene.parameters
    w, n0 = P.couplings[0], scene.initial.xi
    n = np.linspace(-0.25, 1.25, 601)
    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    rows = []
    for phi in (0.8, 0.9, 1.0, 1.1, 1.2, 1.3):
        g = double_well_energy(n, P.epsilon) - w * (phi - 1.0) * (n - n0)
        ax.plot(n, g, label=f"φ = {phi:g}")
        lo, hi = n < 0.5, n >= 0.5
        rows.append((phi, n[lo][np.argmin(g[lo])], g[lo].min(), n[hi][np.argmin(g[hi])], g[hi].min()))
    ax.set(xlabel="n (GPCR fraction ξ)", ylabel="f(n) − w_ξ (φ − 1)(n − n⁰) [MPa]",
           title=f"1: the double well tilted by the coupling\n(w_ξ = {w:.3g} MPa at E = {P.young_modulus:g} MPa)")
    ax.axhline(0, color="k", lw=0.5)
    ax.legend(fontsize=7)
    png = out / "paper-fig1.png"
    fig.savefig(png, dpi=dpi)
    plt.close(fig)
    table = _markdown(["φ", "inactive minimum n", "its energy", "active minimum n", "its energy"],
                      [[f"{p:g}", f"{a:.3f}", f"{b:.4f}", f"{c:.3f}", f"{d:.4f}"] for p, a, b, c, d in rows])
    thick = [r for r in rows if r[0] > 1]
    thin = [r for r in rows if r[0] < 1]
    def gaps(sel):
        return ", ".join(f"φ = {r[0]:g}: {r[4] - r[2]:+.3f} MPa" for r in sel)

    claims = [("thickening (φ > 1) makes the active state the lower minimum", all(r[4] < r[2] for r in thick),
               "active − inactive minimum " + gaps(thick)),
              ("thinning (φ < 1) makes the inactive state the lower minimum", all(r[2] < r[4] for r in thin),
               "active − inactive minimum " + gaps(thin))]
    return png, "### Fig. 1: the tilted double well\n\n" + table + "\n\n" + _verdicts(claims) + "\n"


def fig5A(out: Path, dpi: int = 90):
    """The strain-sensitive law on a homogeneous state: η/η0 = K_r [1 + τ (2 J0 + J0⁻² − 3)] against the areal
    stretch J0 for the τ of Fig. 5B (its study file and τ0; K_r = 1 as in base.toml)."""
    from fipy_rafts.study import load_study
    J = np.linspace(0.6, 1.3, 281)
    trC3 = 2 * J + J ** -2 - 3
    taus = sorted({r.scene.viscosity.tau for r in load_study(HERE / "fig5B-raft-viscosity.toml").runs} | {TAU0})
    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    for tau in taus:
        ax.plot(J, 1 + tau * trC3, label=f"τ = {tau:g}")
    ax.set(xlabel="J0 = A/A_ref (areal stretch)", ylabel="η/η0", yscale="log",
           title="5A: the strain-sensitive law on a homogeneous state")
    ax.axvline(1.0, color="k", lw=0.5)
    ax.legend(fontsize=7)
    png = out / "paper-fig5A.png"
    fig.savefig(png, dpi=dpi)
    plt.close(fig)
    rows = []
    for tau in taus:
        for ratio in (4.0, 10.0):
            from scipy.optimize import brentq
            j = brentq(lambda x: 1 + tau * (2 * x + x ** -2 - 3) - ratio, 0.3, 1.0)
            rows.append([f"{tau:g}", f"{ratio:g}", f"{j:.3f}", f"{1 / j:.3f}"])
    text = ("### Fig. 5A: the strain-sensitive law\n\n" + _markdown(["τ", "η/η0", "J0 (thick side)", "φ = 1/J0"], rows)
            + "\n\nThe paper fits τ0 = 17.35 to the viscosity against area per lipid of Kelley et al. (2020), reading "
            "the area per lipid as J0 on a homogeneous state; the data points are not in the paper, so the fit "
            "cannot be redone here: τ0 is taken as stated.\n")
    return png, text


STUDIES = {"paper-fig3B": fig3B, "paper-fig3A": fig3A, "paper-fig3CD": fig3CD, "paper-fig5B": fig5B,
           "paper-fig6": fig6, "paper-fig7": fig7}
TITLES = {"paper-fig3B": "Figs 3B and 4: activation, raft duration and ξ maps against E (Newtonian, 100 Pa·s)",
          "paper-fig3A": "Fig. 3A: thickness stretch against E at constant viscosities",
          "paper-fig3CD": "Figs 3C–D: weak against tough membranes (Newtonian)",
          "paper-fig5B": "Fig. 5B: raft viscosity with the strain-sensitive law, three τ",
          "paper-fig6": "Fig. 6: outer pressure (strain-sensitive, τ0)",
          "paper-fig7": "Fig. 7: viscosity against the disordered fraction (p_o = 0.8 MPa, τ0)"}


def make(folder, out=None, dpi: int = 90, others=None) -> tuple[Path, Path, str]:
    """Figure and table of one sweep folder (``others``: the other studies' sweeps by name); returns
    (png, md, markdown text)."""
    sw = Sweep(folder)
    if sw.name not in STUDIES:
        raise SystemExit(f"{folder}: study {sw.name!r} is not a paper study ({', '.join(STUDIES)})")
    out = Path(out) if out is not None else sw.folder
    out.mkdir(parents=True, exist_ok=True)
    fig, table, claims = STUDIES[sw.name](sw, out, others or {})
    png = out / f"{sw.name}.png"
    fig.savefig(png, dpi=dpi)
    plt.close(fig)
    text = f"### {TITLES[sw.name]}\n\n{table}\n\n{_verdicts(claims)}\n"
    if sw.failed:
        text += "\nNot completed: " + ", ".join(f"{r['run']} ({r['status']})" for r in sw.failed) + "\n"
    md = out / f"{sw.name}.md"
    md.write_text(text)
    return png, md, text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", nargs="*", help="sweep output folders (results/paper-fig3B, ...)")
    ap.add_argument("--model", action="store_true", help="also draw Figs 1 and 5A from the model core")
    ap.add_argument("--out", help="folder of the figures and tables (default: each sweep folder)")
    args = ap.parse_args(argv)
    if not args.folders and not args.model:
        ap.error("give sweep folders or --model")
    if args.model:
        out = Path(args.out or FIGURES)
        out.mkdir(parents=True, exist_ok=True)
        for png, text in (fig1(out), fig5A(out)):
            (out / (png.stem + ".md")).write_text(text)
            print(text)
            print(f"-> {png}\n")
    sweeps = {Sweep(f).name: f for f in args.folders}
    others = {name: Sweep(f) for name, f in sweeps.items()}
    for name, folder in sweeps.items():
        png, md, text = make(folder, args.out, others=others)
        print(text)
        print(f"-> {png}, {md}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
