"""A quantitative FDI benchmark: every method sees exactly the same records, is calibrated the same
way and is scored by the same metrics.

* :mod:`~kkl_fdi.benchmark.grid` — the records: the scenario grid, chunks, the simulation of a set of
  records, the scenario classes (their seeds: :mod:`~kkl_fdi.benchmark.seeds`);
* :mod:`~kkl_fdi.benchmark.signatures` — the residuals' answer to a unit fault on the records' noise-free
  twins, and the step gain matrix that the signature-matched statistic projects on;
* :mod:`~kkl_fdi.benchmark.rules` — residual sources (KKL observers, the UKF, the bank, the ceiling) and decision
  rules (threshold, CUSUM), their calibration, and the decisions of one method on a set of records;
* :mod:`~kkl_fdi.benchmark.runs` — running it: calibration, chunks, gathering, saved results;
* :mod:`~kkl_fdi.benchmark.report` — summaries, curves, goals, operating points, confusion matrices,
  the comparison with the ceiling.

The names below are those modules' public names, so ``from kkl_fdi import benchmark as bm`` reaches
all of them.
"""
from .grid import (  # noqa: F401
    ABRUPT,
    ABRUPT_BIAS,
    DEFAULT_MAGNITUDES,
    FIELD,
    FIELD_KINDS,
    PARAMETERS,
    SMOOTH,
    BenchmarkSpec,
    calibration_rows,
    chunk_rows,
    fault_class,
    fault_of,
    scenarios,
    simulate_records,
    smallest_magnitudes,
    spec_from_dict,
)
from .report import (  # noqa: F401
    GOALS,
    MODEL_BASED,
    against_ceiling,
    best_method,
    confusion_grid,
    confusion_matrix,
    curve,
    drop_smallest,
    goal_table,
    hybrid_summary,
    lock_table,
    matched_delays,
    matched_view,
    median_interval,
    operating_points,
    shortfalls,
    summarize,
    time_to_detection,
    wilson,
    with_classes,
)
from .rules import (  # noqa: F401
    CEILING,
    HYBRID,
    METHOD_LABELS,
    METHODS,
    ON_REQUEST,
    SLOW,
    alarm_episodes,
    anchor_errors,
    available_methods,
    calibrate,
    check_models,
    cusum,
    evaluate_method,
    sources,
    statistic,
)
from .runs import (  # noqa: F401
    calibrate_run,
    evaluate_rows,
    gather,
    load_calibration,
    load_part,
    load_results,
    obtain_results,
    run_benchmark,
    save_calibration,
    save_hybrid_thresholds,
    save_part,
    save_results,
)
from .seeds import SEED_OFFSET, record_seed_base  # noqa: F401
from .signatures import step_gain_matrix, twin_records, unit_signatures  # noqa: F401
