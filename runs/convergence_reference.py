"""Convergence table of an ensemble study: each observable's mean ± 95 % CI per setting, against the finest.

Reads the ``summary.csv`` of a sweep (for example ``runs/studies/convergence-reference.toml``) whose
grid keys are the settings (cell size, tolerance, ...) and whose seeds form the ensemble, and prints a
Markdown table: per setting and observable the ensemble mean ± the half width of its 95 % Student-t
confidence interval, and a verdict.

Rule: an observable is *converged* at a setting when, over the seeds both settings completed, the
difference of its ensemble mean from the reference setting's lies within the 95 % CI of that
difference (√(CI₁² + CI₂²)); for the activation time and the max thickening the means must also
agree within 2 %.  Two references: the finest mesh at the same tolerance (mark ``h``) and the
tightest tolerance on the same mesh (mark ``tol``).  A setting is converged when it was compared
with a finer mesh and agrees in every comparison.

Run::

    python runs/convergence_reference.py results/convergence-reference/summary.csv [--observables ...]
"""
from __future__ import annotations

import argparse
import math
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fipy_rafts.statistics import mean_confidence_interval  # noqa: E402
from fipy_rafts.sweep import read_summary  # noqa: E402

OBSERVABLES = ("activation_time", "max_thickening", "burst_time", "peak_phi_Lo", "raft_equivalent_duration",
               "raft_fwhm", "raft_viscosity_ratio_resolved", "pattern_wavelength@300s", "pattern_wavelength@445s")
# raft_count@T and raft_mean_area@T are in the summary too, but the reference scene has no cell with
# phi above the component threshold (1.1) at its snapshot times: 0 and NaN in every run
#: observables that must also agree within this relative difference to count as converged
RELATIVE = {"activation_time": 0.02, "max_thickening": 0.02}


def settings_of(rows):
    keys = [k for k in rows[0] if "." in k and k not in ("ligand.seed",)]
    return keys


def paired_difference(rows, ref_rows, name):
    """Over the seeds both settings completed: the difference of the two ensemble means, the
    half width of its 95 % CI (√(CI₁² + CI₂²) of the two means' Student-t intervals), the number of
    seeds, and the reference's mean."""
    ref_by_seed = {r["seed"]: _value(r, name) for r in ref_rows}
    pairs = [(_value(r, name), ref_by_seed[r["seed"]]) for r in rows if r["seed"] in ref_by_seed]
    pairs = [(a, b) for a, b in pairs if math.isfinite(a) and math.isfinite(b)]
    if not pairs:
        return math.nan, math.nan, 0, math.nan
    (ma, ha), (mb, hb) = (mean_confidence_interval([p[i] for p in pairs]) for i in (0, 1))
    half = math.hypot(ha if math.isfinite(ha) else 0.0, hb if math.isfinite(hb) else 0.0)
    return ma - mb, half if len(pairs) > 1 else math.nan, len(pairs), mb


def converged(diff, half, ref_mean, name):
    """The rule: the difference of the means lies within its CI (and within RELATIVE of the reference)."""
    if not (math.isfinite(diff) and math.isfinite(half)):
        return False
    ok = abs(diff) <= half
    if name in RELATIVE:
        ok = ok and abs(diff) <= RELATIVE[name] * abs(ref_mean)
    return ok


def _value(row, name):
    v = row.get(name)
    return v if isinstance(v, float) else math.nan


def table(rows, observables):
    """The Markdown table and the list of settings converged in every observable."""
    keys = settings_of(rows)
    mesh_key = next(k for k in keys if k.startswith("mesh."))
    tol_key = next(k for k in keys if k.startswith("time."))
    groups = defaultdict(list)
    for row in rows:
        if row.get("status") == "completed":
            groups[(row[mesh_key], row[tol_key])].append(row)
    settings = sorted(groups, key=lambda s: (-s[0], -s[1]))
    stats = {s: {name: mean_confidence_interval([_value(r, name) for r in groups[s]]) for name in observables}
             for s in settings}
    wall = {s: mean_confidence_interval([_value(r, "wall_time_s") for r in groups[s]]) for s in settings}

    def mesh_reference(s):      # the finest mesh at the same tolerance
        same = [x for x in settings if x[1] == s[1]]
        return min(same, key=lambda x: x[0])

    def tolerance_reference(s):  # the tightest tolerance on the same mesh
        same = [x for x in settings if x[0] == s[0]]
        return min(same, key=lambda x: x[1])

    lines = [f"| {mesh_key} | {tol_key} | n | wall [s] | " + " | ".join(observables) + " |",
             "|" + "---|" * (4 + len(observables))]
    ok_everywhere = {}
    for s in settings:
        cells, ok_all = [], True
        for name in observables:
            mean, half = stats[s][name]
            marks = []
            for axis, ref in (("h", mesh_reference(s)), ("tol", tolerance_reference(s))):
                if ref == s:
                    continue
                diff, dhalf, npair, ref_mean = paired_difference(groups[s], groups[ref], name)
                ok = converged(diff, dhalf, ref_mean, name)
                ok_all &= ok
                rel = f"{100 * diff / abs(ref_mean):+.1f}%" if math.isfinite(diff) and ref_mean else "n/a"
                marks.append(f"{axis}{'=' if ok else '≠'}({rel}, n={npair})")
            cells.append(f"{mean:.4g} ± {half:.2g}" + (f" {' '.join(marks)}" if marks else ""))
        # a setting counts as converged only when it was compared with a finer mesh (the finest mesh of
        # a tolerance is that tolerance's reference, not a converged setting)
        ok_everywhere[s] = ok_all and mesh_reference(s) != s
        lines.append(f"| {s[0]:g} | {s[1]:g} | {len(groups[s])} | {wall[s][0]:.0f} ± {wall[s][1]:.0f} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines), [s for s in settings if ok_everywhere[s]]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("summary", type=Path)
    ap.add_argument("--observables", nargs="+", default=list(OBSERVABLES))
    args = ap.parse_args(argv)
    rows = read_summary(args.summary)
    present = [o for o in args.observables if o in rows[0]]
    text, converged_settings = table(rows, present)
    print(text)
    print()
    print("marks: h= / h≠ agrees / disagrees with the finest mesh at the same tolerance, tol= / tol≠ with the "
          "tightest tolerance on the same mesh: over the seeds both completed (n), the difference of the means "
          "lies within its 95 % CI, and for the activation time and the max thickening the mean difference "
          "(in brackets, relative to the reference) is within 2 %; n in the third column = completed runs")
    print("settings converged in every observable shown (compared with a finer mesh, and agreeing in every "
          "comparison): "
          + (", ".join(f"{h:g} um / {t:g}" for h, t in converged_settings) or "none"))


if __name__ == "__main__":
    main()
