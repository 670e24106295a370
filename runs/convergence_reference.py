"""Convergence table of an ensemble study: each observable's mean ± 95 % CI per setting, against the finest.

Reads the ``summary.csv`` of a sweep (for example ``runs/studies/convergence-reference.toml``) whose
grid keys are the settings (cell size, tolerance, ...) and whose seeds form the ensemble, and prints a
Markdown table: per setting and observable the ensemble mean ± the half width of its 95 % Student-t
confidence interval, and a verdict.

Rule: an observable is *converged* at a setting when the difference of its ensemble mean from the
finest setting's (the last row: smallest cell size, then smallest tolerance) lies within the 95 %
CI of that difference (√(CI₁² + CI₂²)); for the activation time and the max thickening the means
must also agree within 2 %.  ``=`` marks converged, ``≠`` not, ``ref`` the finest setting.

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

from fipy_rafts.observables import mean_confidence_interval  # noqa: E402
from fipy_rafts.sweep import read_summary  # noqa: E402

OBSERVABLES = ("activation_time", "max_thickening", "burst_time", "peak_phi_Lo", "raft_equivalent_duration",
               "raft_fwhm", "raft_viscosity_ratio_resolved", "raft_count@300s", "raft_mean_area@300s",
               "pattern_wavelength@300s")
#: observables that must also agree within this relative difference to count as converged
RELATIVE = {"activation_time": 0.02, "max_thickening": 0.02}


def settings_of(rows):
    keys = [k for k in rows[0] if "." in k and k not in ("ligand.seed",)]
    return keys


def converged(mean, half, ref_mean, ref_half, name):
    if not (math.isfinite(mean) and math.isfinite(ref_mean)):
        return False
    width = math.hypot(half if math.isfinite(half) else 0.0, ref_half if math.isfinite(ref_half) else 0.0)
    ok = abs(mean - ref_mean) <= width
    if name in RELATIVE:
        ok = ok and abs(mean - ref_mean) <= RELATIVE[name] * abs(ref_mean)
    return ok


def table(rows, observables):
    keys = settings_of(rows)
    groups = defaultdict(list)
    for row in rows:
        if row.get("status") == "completed":
            groups[tuple(row[k] for k in keys)].append(row)

    def order(setting):
        return tuple(-float(str(v).split()[0]) if v is not None else 0.0 for v in setting)

    settings = sorted(groups, key=order)
    finest = settings[-1]
    stats = {s: {name: mean_confidence_interval([r.get(name) if isinstance(r.get(name), float) else math.nan
                                                 for r in groups[s]]) for name in observables}
             for s in settings}
    lines = ["| " + " | ".join(keys) + " | n | " + " | ".join(observables) + " |",
             "|" + "---|" * (len(keys) + 1 + len(observables))]
    for s in settings:
        cells = []
        for name in observables:
            mean, half = stats[s][name]
            if s == finest:
                mark = "ref"
            else:
                mark = "=" if converged(mean, half, *stats[finest][name], name) else "≠"
            cells.append(f"{mean:.4g} ± {half:.2g} {mark}")
        lines.append("| " + " | ".join(str(v) for v in s) + f" | {len(groups[s])} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("summary", type=Path)
    ap.add_argument("--observables", nargs="+", default=list(OBSERVABLES))
    args = ap.parse_args(argv)
    rows = read_summary(args.summary)
    present = [o for o in args.observables if o in rows[0]]
    print(table(rows, present))


if __name__ == "__main__":
    main()
