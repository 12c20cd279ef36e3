"""Evaluation: scan metrics (CD, EMD), detection AP, trajectory AADE / AFDE, tracking metrics, reports.

Entry points, one report module per stage: `scan_report.run_evaluate_scans` (``evaluate-scans``),
`detection_report.run_evaluate_detections`, `trajectory_report.run_evaluate_trajectories`,
`tracking_report.run_evaluate_tracking`, `scaling_report.run_evaluate_scaling` (``evaluate-scaling``),
`promotion.run_pipeline_record` (``pipeline``: what retraining promotes, and the promotion rule)
and `summary_report.run_evaluate_summary` (``evaluate-summary``, the front page). The metrics live in
the `*_metrics` modules, the figures in `*_plots`, the paper's tables in `table1` and `table3`.
"""
