"""Observables of a run (model guide §7): of one state (:mod:`.state`), of its pattern (:mod:`.pattern`)
and over its time series (:mod:`.series`).  Every public name is importable from here.
"""
from ..statistics import mean_confidence_interval
from .pattern import PATTERN_COLUMNS, StructureFactor, cell_adjacency, component_count, pattern_observables, raft_components
from .series import (BURST_THRESHOLD, MIN_RAFT_FRACTION, TimeSeriesSummary, equivalent_duration, first_crossing,
                     full_width_half_maximum, intervals_above, peak_time, time_above)
from .state import (RICH_LEVEL, SNAPSHOT_COLUMNS, TIME_SERIES_COLUMNS, free_energy, raft_selector, snapshot_observables,
                    state_observables)

__all__ = ["raft_selector", "snapshot_observables", "state_observables", "free_energy", "SNAPSHOT_COLUMNS",
           "TIME_SERIES_COLUMNS", "peak_time", "time_above", "intervals_above", "TimeSeriesSummary",
           "full_width_half_maximum", "equivalent_duration", "cell_adjacency", "raft_components", "component_count",
           "StructureFactor", "pattern_observables", "PATTERN_COLUMNS", "MIN_RAFT_FRACTION", "BURST_THRESHOLD",
           "first_crossing", "RICH_LEVEL", "mean_confidence_interval"]
