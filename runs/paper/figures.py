"""Figures and tables of the paper studies (issue 12, item 3), from the sweeps' outputs.

    python runs/paper/figures.py results/paper-A                  # one sweep folder (its study.toml names it)
    python runs/paper/figures.py results/paper-*  --out runs/paper/figures

Each sweep folder (`fipy-rafts sweep runs/paper/<study>.toml`) holds `study.toml`, `summary.csv` and the
run folders. For each one this writes, into --out (default: the sweep folder):

    <study>.png   the study's figure (Agg backend)
    <study>.md    its table against the paper's numbers (model guide §8), one verdict per claim

and prints the table. Reads only the sweep's files (fipy_rafts.sweep.read_summary, fipy_rafts.read_timeseries,
fipy_rafts.read_snapshot); any number of seeds, missing runs are left out (a run that did not complete is
listed under the table). Cost: a few seconds.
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
from fipy_rafts.sweep import read_summary  # noqa: E402

HERE = Path(__file__).resolve().parent
FIGURES = HERE / "figures"
MPa_s_to_Pa_s = 1e6


# ------------------------------------------------------------------ reading a sweep
class Sweep:
    """A sweep folder: its study name and keys, the completed rows and their run folders."""

    def __init__(self, folder):
        self.folder = Path(folder)
        study = tomllib.loads((self.folder / "study.toml").read_text())
        self.name = study["study"]["name"]
        self.all_rows = read_summary(self.folder / "summary.csv")
        for r in self.all_rows:
            # max phi after t = 0 (the summary's max_phi counts phi = 1 at t = 0): phi_rest (1 + max thickening)
            rest, thick = r.get("rest_phi"), r.get("max_thickening")
            r["max_phi_after_start"] = rest * (1 + thick) if isinstance(rest, float) and isinstance(thick, float) \
                else math.nan
        self.rows = [r for r in self.all_rows if r.get("status") == "completed"]
        self.failed = [r for r in self.all_rows if r.get("status") != "completed"]
        lead = list(self.all_rows[0]) if self.all_rows else []
        stop = lead.index("seed") if "seed" in lead else len(lead)
        self.keys = [k for k in lead[1:stop] if k != "case"]

    def series(self, row) -> dict:
        return fr.read_timeseries(self.folder / row["folder"] / "timeseries.csv")

    def snapshots(self, row) -> list[Path]:
        return sorted((self.folder / row["folder"] / "snapshots").glob("t*.npz"))

    def groups(self, *keys) -> dict:
        """Completed rows grouped by the values of ``keys`` (the seeds of one setting together)."""
        out = defaultdict(list)
        for r in self.rows:
            out[tuple(r.get(k) for k in keys)].append(r)
        return dict(sorted(out.items(), key=lambda kv: tuple(_sortable(v) for v in kv[0])))


def _sortable(v):
    return (0, v, "") if isinstance(v, float) else (1, 0.0, str(v))


def _values(rows, key):
    return np.array([r[key] if isinstance(r.get(key), float) else math.nan for r in rows], dtype=float)


def _stat(rows, key, fmt="{:.3g}"):
    """'mean (min–max)' over the seeds, or the value of a single run."""
    v = _values(rows, key)
    v = v[np.isfinite(v)]
    if not v.size:
        return "—"
    if v.size == 1:
        return fmt.format(v[0])
    return f"{fmt.format(v.mean())} ({fmt.format(v.min())}–{fmt.format(v.max())})"


def _mean(rows, key):
    v = _values(rows, key)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else math.nan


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
    return f"η0 = {eta_MPa_s * MPa_s_to_Pa_s:g} Pa·s"


def _xi_rich_fraction(sw: Sweep, row, t: float, level: float = 0.5) -> float:
    """Area fraction (reference areas) with ξ > level in the run's snapshot at time t (NaN without one)."""
    for path in sw.snapshots(row):
        s = fr.read_snapshot(path)
        if abs(s["t"] - t) < 1e-6:
            a = s["cell_areas"]
            return float(a[s["fields"]["xi"] > level].sum() / a.sum())
    return math.nan


def _resolved_viscosity(series, min_fraction=0.02):
    """η̄_raft/η0 where rafts are resolved (φ_Lo ≥ min_fraction), NaN elsewhere."""
    lo = np.asarray(series["phi_Lo"], dtype=float)
    return np.where(lo >= min_fraction, np.asarray(series["raft_viscosity_ratio"], dtype=float), np.nan)


# ------------------------------------------------------------------ the studies
def study_A(sw: Sweep, out: Path):
    E, eta = "parameters.young_modulus", "viscosity.eta0"
    groups = sw.groups(eta, E)
    body = [[_eta_label(k[0]), f"{k[1]:g}", len(rows), _stat(rows, "max_phi_after_start", "{:.3f}"),
             _stat(rows, "max_thickening", "{:.2f}"), _stat(rows, "max_thickening_time", "{:.0f}")]
            for k, rows in groups.items()]
    table = _markdown(["viscosity", "E [MPa]", "seeds", "max φ (t > 0)", "max φ/φ_rest − 1", "t(max φ) [s]"],
                      body)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), layout="constrained")
    claims = []
    by_eta = defaultdict(list)
    for (e, mod), rows in groups.items():
        by_eta[e].append((mod, rows))
    for e, items in sorted(by_eta.items()):
        xs = [m for m, _ in items]
        for ax, key in zip(axes, ("max_phi_after_start", "max_thickening")):
            ax.plot(xs, [_mean(r, key) for _, r in items], "o-", label=_eta_label(e))
            for m, r in items:
                ax.plot([m] * len(r), _values(r, key), ".", color="0.6")
        absolute = _monotone([_mean(r, "max_phi_after_start") for _, r in items])
        claims.append((f"max φ grows with E at {_eta_label(e)}", absolute,
                       ", ".join(f"{m:g} MPa: {_mean(r, 'max_phi_after_start'):.3f}" for m, r in items)))
        grows = _monotone([_mean(r, "max_thickening") for _, r in items])
        claims.append((f"max φ/φ_rest − 1 grows with E at {_eta_label(e)}", grows,
                       ", ".join(f"{m:g} MPa: {_mean(r, 'max_thickening'):.3f}" for m, r in items)))
    axes[0].axhspan(1.2, 1.5, color="C2", alpha=0.15, label="paper φ − 1: 20–50 %")
    axes[1].axhspan(0.2, 0.5, color="C2", alpha=0.15, label="paper: 20–50 %")
    axes[0].set(xlabel="E [MPa]", ylabel="max φ (t > 0)")
    axes[1].set(xlabel="E [MPa]", ylabel="max φ / φ_rest − 1")
    axes[0].legend(fontsize=7)
    fig.suptitle("A: largest thickness stretch against E")
    th = _values(sw.rows, "max_thickening")
    ph = _values(sw.rows, "max_phi_after_start")
    claims.insert(0, ("φ − 1 of 20–50 % (read as max φ − 1)",
                      bool(np.all((ph > 1.2) & (ph < 1.5))) if ph.size else None,
                      f"max φ − 1 from {np.nanmin(ph) - 1:.2f} to {np.nanmax(ph) - 1:.2f}"
                      if ph.size else "no runs"))
    claims.insert(1, ("20–50 % read over the rest state (max φ/φ_rest − 1)",
                      bool(np.all((th > 0.2) & (th < 0.5))) if th.size else None,
                      f"from {np.nanmin(th):.2f} to {np.nanmax(th):.2f}" if th.size else "no runs"))
    etas = sorted(by_eta)
    if len(etas) == 2:
        lo, hi = (dict((m, _mean(r, "max_phi_after_start")) for m, r in by_eta[e]) for e in etas)
        diffs = [abs(hi[m] - lo[m]) / lo[m] for m in lo if m in hi]
        claims.append(("the viscosity barely matters (max φ within 5 %)",
                       bool(max(diffs) < 0.05) if diffs else None,
                       f"largest relative difference {max(diffs):.3f}" if diffs else "—"))
    return fig, table, claims


def study_B(sw: Sweep, out: Path):
    E = "parameters.young_modulus"
    groups = sw.groups(E)
    for rows in groups.values():
        for r in rows:
            r["xi_rich_800"] = _xi_rich_fraction(sw, r, 800.0)
            r["xi_rich_last"] = _xi_rich_fraction(sw, r, r.get("t_end") or math.nan)
    body = [[f"{k[0]:g}", len(r), _stat(r, "activation_time", "{:.0f}"), _stat(r, "raft_lifespan", "{:.0f}"),
             _stat(r, "peak_phi_Lo", "{:.2f}"), _stat(r, "xi_rich_800", "{:.3f}"), _stat(r, "xi_rich_last", "{:.3f}")]
            for k, r in groups.items()]
    table = _markdown(["E [MPa]", "seeds", "activation [s]", "lifespan (φ_Lo > 0.05) [s]", "peak φ_Lo",
                       "area ξ > 0.5 at 800 s", "area ξ > 0.5 at the end"], body)
    mods = [k[0] for k in groups]
    act = [_mean(r, "activation_time") for r in groups.values()]
    life = [_mean(r, "raft_lifespan") for r in groups.values()]
    rich800 = [_mean(r, "xi_rich_800") for r in groups.values()]
    rich_end = [_mean(r, "xi_rich_last") for r in groups.values()]
    # the maps: xi at the snapshot times, seed of the first row, three moduli (smallest, middle, largest)
    pick = [mods[0], 5.0 if 5.0 in mods else mods[len(mods) // 2], mods[-1]] if len(mods) >= 3 else mods
    maps = [(m, groups[(m,)][0]) for m in dict.fromkeys(pick)]
    times = max((len(sw.snapshots(r)) for _, r in maps), default=0)
    fig = plt.figure(figsize=(9, 3.2 + 2.0 * len(maps)), layout="constrained")
    sub = fig.subfigures(2, 1, height_ratios=[3.2, 2.0 * max(len(maps), 1)])
    ax = sub[0].subplots(1, 2)
    for a, y, lab in ((ax[0], "activation_time", "activation [s]"), (ax[1], "raft_lifespan", "lifespan [s]")):
        a.plot(mods, [_mean(r, y) for r in groups.values()], "o-")
        for m, r in zip(mods, groups.values()):
            a.plot([m] * len(r), _values(r, y), ".", color="0.6")
        a.set(xlabel="E [MPa]", ylabel=lab)
    ax[0].axhline(430, color="C2", ls="--", label="paper ≈ 430 s (soft)")
    ax[1].axhline(10, color="C2", ls="--", label="paper ≈ 10 s soft")
    ax[1].axhline(100, color="C3", ls=":", label="paper ≤ 100 s stiff")
    for a in ax:
        a.legend(fontsize=7)
    if times:
        grid = sub[1].subplots(len(maps), times, squeeze=False)
        for i, (m, row) in enumerate(maps):
            for j, snap in enumerate(sw.snapshots(row)):
                s = fr.read_snapshot(snap)
                g = grid[i, j]
                g.tripcolor(*s["vertices"].T, s["triangles"], facecolors=s["fields"]["xi"], vmin=0, vmax=1.1,
                            cmap="viridis")
                g.set(aspect="equal", xticks=[], yticks=[])
                g.set_title(f"E {m:g}, t {s['t']:g} s", fontsize=7)
    sub[0].suptitle("B: activation and raft lifespan against E; maps of ξ")
    claims = [
        ("activation ≈ 430 s at the softest E", abs(act[0] - 430) < 30 if act else None,
         f"{act[0]:.0f} s at {mods[0]:g} MPa" if act else "—"),
        ("stiffer → later activation", _monotone(act), ", ".join(f"{a:.0f}" for a in act)),
        ("lifespan ≈ 10 s when soft (rafts present)", (0 < life[0] < 30) if life else None,
         f"{life[0]:.0f} s at {mods[0]:g} MPa" + (" (no raft: φ_Lo never above the threshold)" if life and life[0] == 0
                                                 else "") if life else "—"),
        ("stiffer → longer lifespan", _monotone(life), ", ".join(f"{v:.0f}" for v in life)),
        ("the stiff lifespan is ≈ 100 s (50–200 s)", (50 <= life[-1] <= 200) if life else None,
         f"{life[-1]:.0f} s at {mods[-1]:g} MPa" if life else "—"),
        ("soft ξ-rich islands nearly gone by 800 s (area ξ > 0.5 below 0.05 at the softest E)",
         (rich800[0] < 0.05) if rich800 and math.isfinite(rich800[0]) else None,
         ", ".join(f"{m:g} MPa: {v:.3f}" for m, v in zip(mods, rich800))),
        ("stiffer → more persistent islands (area ξ > 0.5 at the end grows with E)", _monotone(rich_end)
         if rich_end else None, ", ".join(f"{m:g} MPa: {v:.3f}" for m, v in zip(mods, rich_end))),
    ]
    return fig, table, claims


def study_CD(sw: Sweep, out: Path):
    eta = "viscosity.eta0"
    groups = sw.groups(eta)
    for rows in groups.values():
        for r in rows:     # from the series: a tough membrane never ends its creep (no max_thickening)
            s = sw.series(r)
            t, phi = np.asarray(s["t"], dtype=float), np.asarray(s["phi_max"], dtype=float)
            k = int(np.argmax(np.where(t > 0, phi, -np.inf)))
            r["max_phi_series"], r["max_phi_series_time"] = float(phi[k]), float(t[k])
            # the raft thickening over the membrane mean, free of the slow creep of a tough membrane
            excess = phi - np.asarray(s["phi_mean"], dtype=float)
            j = int(np.nanargmax(excess))
            r["excess"], r["excess_time"] = float(excess[j]), float(t[j])
    body = [[_eta_label(k[0]), len(r), _stat(r, "activation_time", "{:.0f}"), _stat(r, "max_phi_series", "{:.3f}"),
             _stat(r, "max_phi_series_time", "{:.0f}"), _stat(r, "excess", "{:.3f}"),
             _stat(r, "excess_time", "{:.0f}"), _stat(r, "peak_phi_Lo", "{:.2f}")] for k, r in groups.items()]
    table = _markdown(["case", "seeds", "activation [s]", "max φ (t > 0)", "t(max φ) [s]", "max (max φ − mean φ)",
                       "its time [s]", "peak φ_Lo"], body)
    fig, ax = plt.subplots(1, 3, figsize=(11, 3.2), layout="constrained")
    for i, (k, rows) in enumerate(groups.items()):
        for j, r in enumerate(rows):
            s = sw.series(r)
            kw = dict(color=f"C{i}", alpha=1.0 if j == 0 else 0.35, label=_eta_label(k[0]) if j == 0 else None)
            ax[0].plot(s["t"], s["xi_mean"], **kw)
            ax[1].plot(s["t"], s["phi_max"], **kw)
            ax[2].plot(s["t"], s["phi_Lo"], **kw)
    for a, lab in zip(ax, ("mean ξ", "max φ", "φ_Lo")):
        a.set(xlabel="t [s]", ylabel=lab)
    ax[0].legend(fontsize=7)
    fig.suptitle("C/D: weak against tough membranes")
    keys = list(groups)
    act = [_mean(groups[k], "activation_time") for k in keys]
    mphi = [_mean(groups[k], "excess") for k in keys]
    tphi = [_mean(groups[k], "excess_time") for k in keys]
    tmax = [_mean(groups[k], "max_phi_series_time") for k in keys]
    claims = [
        ("the same GPCR kinetics (activation within 5 %)",
         bool(max(act) - min(act) < 0.05 * min(act)) if act else None, ", ".join(f"{a:.0f} s" for a in act)),
        ("tough → weaker thickening (max φ − mean φ)", _monotone(mphi, increasing=False),
         ", ".join(f"{v:.3f}" for v in mphi)),
        ("tough → slower (later max φ)", _monotone(tmax), ", ".join(f"{v:.0f} s" for v in tmax)),
        ("tough → slower (later peak of max φ − mean φ)", _monotone(tphi), ", ".join(f"{v:.0f} s" for v in tphi)),
    ]
    return fig, table, claims


def study_tau(sw: Sweep, out: Path):
    tau = "viscosity.tau"
    groups = sw.groups(tau)
    body = [[f"{k[0]:g}", len(r), _stat(r, "raft_viscosity_ratio_resolved", "{:.2f}"),
             _stat(r, "raft_viscosity_ratio_resolved_time", "{:.0f}"), _stat(r, "max_phi_after_start", "{:.3f}"),
             _stat(r, "peak_phi_Lo", "{:.2f}")] for k, r in groups.items()]
    table = _markdown(["τ", "seeds", "peak η̄_raft/η0 (φ_Lo ≥ min fraction)", "its time [s]", "max φ",
                       "peak φ_Lo"], body)
    fig, ax = plt.subplots(figsize=(6, 3.4), layout="constrained")
    for i, (k, rows) in enumerate(groups.items()):
        for j, r in enumerate(rows):
            s = sw.series(r)
            ax.plot(s["t"], _resolved_viscosity(s, r.get("min_raft_fraction") or 0.02), color=f"C{i}",
                    alpha=1.0 if j == 0 else 0.35, label=f"τ = {k[0]:g}" if j == 0 else None)
    ax.axhspan(4, 10, color="C2", alpha=0.15, label="paper: 4–10× at peak")
    ax.set(xlabel="t [s]", ylabel="η̄_raft/η0 (where φ_Lo ≥ min fraction)")
    ax.legend(fontsize=7)
    fig.suptitle("τ: raft viscosity against time")
    peaks = [_mean(r, "raft_viscosity_ratio_resolved") for r in groups.values()]
    taus = [k[0] for k in groups]
    mid = peaks[len(peaks) // 2] if peaks else math.nan
    claims = [("4–10× at peak activity (τ0)", (4 <= mid <= 10) if math.isfinite(mid) else None,
               f"{mid:.2f} at τ = {taus[len(taus) // 2]:g}" if peaks else "—"),
              ("grows with τ", _monotone(peaks), ", ".join(f"{p:.2f}" for p in peaks))]
    return fig, table, claims


def study_po(sw: Sweep, out: Path):
    po = "parameters.outer_pressure"
    groups = sw.groups(po)
    obs = (("raft_viscosity_ratio_resolved", "peak η̄_raft/η0", "{:.2f}"),
           ("max_phi_after_start", "max φ (t > 0)", "{:.3f}"),
           ("max_thickening", "max φ/φ_rest − 1", "{:.2f}"), ("peak_phi_Lo", "peak φ_Lo", "{:.2f}"))
    body = [[f"{k[0]:g}", len(r)] + [_stat(r, o, f) for o, _, f in obs] for k, r in groups.items()]
    table = _markdown(["p_o [MPa]", "seeds"] + [lab for _, lab, _ in obs], body)
    fig, ax = plt.subplots(1, len(obs), figsize=(12, 3.0), layout="constrained")
    xs = [k[0] for k in groups]
    claims = []
    for a, (o, lab, _) in zip(ax, obs):
        means = [_mean(r, o) for r in groups.values()]
        a.plot(xs, means, "o-")
        for x, r in zip(xs, groups.values()):
            a.plot([x] * len(r), _values(r, o), ".", color="0.6")
        a.set(xlabel="p_o [MPa]", ylabel=lab)
        claims.append((f"{lab} falls with p_o", _monotone(means, increasing=False),
                       ", ".join(f"{v:.3g}" for v in means)))
    fig.suptitle("p_o: raft viscosity, thickening and φ_Lo against the outer pressure")
    return fig, table, claims


def study_phiLd(sw: Sweep, out: Path):
    Q, n = "ligand.amount_ratio", "ligand.spot_count"
    rows = sw.rows
    def plain(v):
        return f"{v:g}" if isinstance(v, float) else str(v)

    body = [[plain(r.get(n) if r.get(n) is not None else r.get("case")), f"{r[Q]:g}", plain(r.get("seed")),
             f"{1 - r['peak_phi_Lo']:.2f}", f"{r['raft_viscosity_ratio_resolved']:.2f}"
             if math.isfinite(r.get("raft_viscosity_ratio_resolved", math.nan)) else "—"]
            for r in sorted(rows, key=lambda r: (r.get(n) or 0, r[Q], r.get("seed") or 0))]
    table = _markdown(["pattern (spots)", "Q_L/Q", "seed", "φ_Ld = 1 − peak φ_Lo", "peak η̄_raft/η0"], body)
    fig, ax = plt.subplots(figsize=(6, 3.4), layout="constrained")
    cases = defaultdict(list)
    for r in rows:
        cases[r.get("case") or r.get(n)].append(r)
    for i, (c, rs) in enumerate(cases.items()):
        ax.plot(1 - _values(rs, "peak_phi_Lo"), _values(rs, "raft_viscosity_ratio_resolved"), "o", color=f"C{i}",
                label=str(c))
    ax.set(xlabel="φ_Ld = 1 − peak φ_Lo", ylabel="peak η̄_raft/η0 (raft-selector mean with K_r)")
    ax.legend(fontsize=7)
    fig.suptitle("φ_Ld: raft viscosity against the disordered fraction")
    ld = 1 - _values(rows, "peak_phi_Lo")
    v = _values(rows, "raft_viscosity_ratio_resolved")
    ok = np.isfinite(ld) & np.isfinite(v)
    claims = [("φ_Ld spans 0.5–1", bool(ld.size and np.nanmin(ld) <= 0.55 and np.nanmax(ld) >= 0.95)
               if ld.size else None, f"{np.nanmin(ld):.2f}–{np.nanmax(ld):.2f}" if ld.size else "—")]
    if ok.sum() >= 2:
        ordered, disordered = v[ok][np.argmin(ld[ok])], v[ok][np.argmax(ld[ok])]
        ratio = ordered / disordered
        claims.append(("≈ 2× viscosity from mostly disordered to mostly ordered (η̄_raft/η0 at the smallest "
                       "over that at the largest φ_Ld with rafts)", 1.5 <= ratio <= 2.5, f"{ratio:.2f}"))
    else:
        claims.append(("≈ 2× viscosity from disordered to ordered", None, "fewer than two runs with rafts"))
    return fig, table, claims


STUDIES = {"paper-A": study_A, "paper-B": study_B, "paper-CD": study_CD, "paper-tau": study_tau,
           "paper-po": study_po, "paper-phiLd": study_phiLd}
TITLES = {"paper-A": "A: thickening against E", "paper-B": "B: activation and lifespan against E",
          "paper-CD": "C/D: weak against tough", "paper-tau": "τ: raft viscosity against time",
          "paper-po": "p_o: outer pressure", "paper-phiLd": "φ_Ld: ligand amount and pattern"}


def make(folder, out=None, dpi: int = 90) -> tuple[Path, Path, str]:
    """Figure and table of one sweep folder; returns (png, md, markdown text)."""
    sw = Sweep(folder)
    if sw.name not in STUDIES:
        raise SystemExit(f"{folder}: study {sw.name!r} is not a paper study ({', '.join(STUDIES)})")
    out = Path(out) if out is not None else sw.folder
    out.mkdir(parents=True, exist_ok=True)
    fig, table, claims = STUDIES[sw.name](sw, out)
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
    ap.add_argument("folders", nargs="+", help="sweep output folders (results/paper-A, ...)")
    ap.add_argument("--out", help="folder of the figures and tables (default: each sweep folder)")
    args = ap.parse_args(argv)
    for folder in args.folders:
        png, md, text = make(folder, args.out)
        print(text)
        print(f"-> {png}, {md}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
