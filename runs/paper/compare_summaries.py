"""Compare two runs of the paper's studies run by run: did a code change move the results?

For every study folder present in both parents (``paper-fig3B`` ...), the runs of the same label
(the label carries the scene hash, so the same physics) are paired and, per observable, the largest
relative difference over the runs is printed, with whether every run took the same number of steps.
Also the sum of the new runs' own wall and CPU times (with the sweep's wall time, which
``reproduce.py`` logs, this gives the sweep's parallel efficiency: sum of run walls / (workers × wall)).

    python runs/paper/compare_summaries.py runs/paper/summaries results            # committed against a rerun
    python runs/paper/compare_summaries.py runs/paper/summaries results --observables activation_time max_phi

Cost: reads the summary.csv files only (under a second).
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

OBSERVABLES = ("activation_time", "max_phi_after_creep", "raft_duration_longest", "burst_time", "peak_phi_Lo",
               "raft_viscosity_ratio_at_activation")


def _rows(folder: Path) -> dict:
    with open(folder / "summary.csv", newline="") as fh:
        return {r["run"]: r for r in csv.DictReader(fh)}


def _float(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def compare(old: dict, new: dict, observables=OBSERVABLES) -> dict:
    """Per observable the largest |new − old| / |old| over the runs both hold (NaN when no pair is
    finite), ``same_steps`` and the number of runs paired."""
    common = sorted(set(old) & set(new))
    out = {"runs": len(common), "same_steps": all(old[r].get("steps") == new[r].get("steps") for r in common)}
    for name in observables:
        worst = math.nan
        for r in common:
            a, b = _float(old[r].get(name)), _float(new[r].get(name))
            if math.isfinite(a) and math.isfinite(b) and a != 0:
                d = abs(b - a) / abs(a)
                worst = d if not math.isfinite(worst) else max(worst, d)
        out[name] = worst
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path, help="parent folder of the reference study folders")
    ap.add_argument("new", type=Path, help="parent folder of the study folders to check")
    ap.add_argument("--observables", nargs="+", default=list(OBSERVABLES))
    args = ap.parse_args(argv)
    studies = sorted(p.name for p in args.old.glob("paper-*") if (p / "summary.csv").is_file()
                     and (args.new / p.name / "summary.csv").is_file())
    if not studies:
        print(f"compare_summaries: no study folder with a summary.csv in both {args.old} and {args.new}",
              file=sys.stderr)
        return 2
    head = ["study", "runs", "same steps"] + args.observables + ["new: sum of run walls [s]", "CPU [s]"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for study in studies:
        old, new = _rows(args.old / study), _rows(args.new / study)
        c = compare(old, new, args.observables)
        walls = sum(_float(r.get("wall_time_s")) for r in new.values())
        cpus = sum(_float(r.get("cpu_time_s")) for r in new.values())
        cells = [study, f"{c['runs']} of {len(old)}", "yes" if c["same_steps"] else "no"]
        cells += [f"{c[n]:.1e}" for n in args.observables] + [f"{walls:.0f}", f"{cpus:.0f}"]
        print("| " + " | ".join(cells) + " |")
    print("\n(largest relative difference over the paired runs, per observable)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
