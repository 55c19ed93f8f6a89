"""Long fault-free operation: thresholds for a stated number of false alarms per day, and the
observer after hours of phase drift.

The thresholds of Sec. III-B/C (τ_i of book eq-tau, r_Δ of book eq-rdelta (the paper's empirical_threshold)) and their
empirical versions are calibrated on 30-s runs: a false-alarm rate of a few percent per 30-s run is
dozens of alarms per day. This package simulates fault-free operation as long records (hours each, the
phases drifting as they do), runs the detector over them block by block (:meth:`kkl_fdi.fdi.Detector.process`,
memory bounded) and keeps the running maxima of r_i and r̃_i at a resolution of about a second.

* **Calibration** (:func:`calibrate`): per sensor, the maxima of r_i over blocks of ``gumbel_s`` seconds are
  fitted by a Gumbel law (the extreme-value limit of block maxima of light-tailed noise; Coles, *An
  Introduction to Statistical Modeling of Extreme Values*, 2001, ch. 3). The threshold is the block-maximum
  quantile exceeded on average ``R·gumbel_s/86 400`` times per block, R the sensor's share of the target
  rate: half of the target goes to detection (split evenly over the sensors), half to isolation (one
  r_Δ, fitted on the block maxima of max_i r̃_i).
* **CUSUM on r_i** (the benchmark's ``geometry-cusum-r``, standardised by the benchmark's fault-free μ_i, s_i):
  the running maxima of its statistics g_i are kept too, and each sensor's threshold h_i is fitted the same
  way with the whole target split over the sensors (one statistic detects and isolates).
* **Validation** (:func:`count_events`): on records of independent seeds, every maximal run of seconds in
  which a threshold is exceeded is one false alarm. The rate per hour carries an exact (Garwood) 95 %
  Poisson interval.

One module per concept, each importing only those above it:

* :mod:`.records`: the long fault-free records (:class:`LongRunSpec`, :func:`simulate_blocks`, :func:`run_parts`);
* :mod:`.extremes`: block maxima and their Gumbel fits (:func:`calibrate`, :func:`calibrate_cusum`), the
  CUSUM's tail check and drift (:func:`tail_check`, :func:`choose_drift`);
* :mod:`.alarms`: counting false alarms (:func:`count_events`, :func:`count_cusum_events`, :func:`poisson_interval`);
* :mod:`.cost`: the thresholds on the benchmark's records (:func:`cost_of_thresholds`) and at a start of the
  observer (:func:`start_maxima`, :func:`with_start`);
* :mod:`.choice`: the method ``kkl-fdi detect`` uses by default (:func:`choose_method`);
* :mod:`.study`: the study's files (:func:`save_part`, :func:`load_part`, :func:`gather`, :func:`obtain`).

The daily thresholds file that the study writes beside the observer is read and written by
:mod:`kkl_fdi.thresholds`. Every name below is importable from the package itself
(``from kkl_fdi import longrun as L; L.calibrate(...)``).
"""
from __future__ import annotations

from .alarms import count_cusum_events, count_events, episodes, poisson_interval
from .choice import CLI_METHODS, choose_method, setting_label
from .cost import cost_of_thresholds, start_maxima, with_start
from .extremes import (
    DAY_S,
    block_maxima,
    calibrate,
    calibrate_cusum,
    choose_drift,
    chosen_g,
    gumbel_threshold,
    tail_check,
)
from .records import PARTS, SEED_OFFSET, LongRunSpec, grid, run_parts, simulate_blocks
from .study import (
    ARRAYS,
    bench_calibration,
    cusum_from_benchmark,
    gather,
    load_part,
    obtain,
    part_stem,
    save_part,
    summarize,
)

__all__ = [
    "ARRAYS", "CLI_METHODS", "DAY_S", "PARTS", "SEED_OFFSET", "LongRunSpec", "bench_calibration", "block_maxima",
    "calibrate", "calibrate_cusum", "choose_drift", "choose_method", "chosen_g", "cost_of_thresholds",
    "count_cusum_events", "count_events", "cusum_from_benchmark", "episodes", "gather", "grid", "gumbel_threshold",
    "load_part", "obtain", "part_stem", "poisson_interval", "run_parts", "save_part", "setting_label",
    "simulate_blocks", "start_maxima", "summarize", "tail_check", "with_start",
]
