"""Evaluation-only code of the benchmarks: nothing in the product imports it.

- :mod:`app.benches.eval.sim_check`: do grasps close on the asked ground-truth part (labelled
  simulated scans, the true geometry)?
- :mod:`app.benches.eval.baseline_points`: the point-based baseline the query is compared to.
"""
