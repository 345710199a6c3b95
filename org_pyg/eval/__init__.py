"""Evaluation: pose errors and their summaries, RIO10's DCRE and Score
(:mod:`.metrics`, :mod:`.depth`), running a model over a split (:mod:`.prediction`),
RIO10's text formats (:mod:`.rio10_format`, also as ``read_rio10_poses`` /
``write_rio10_poses`` here) and figures (:mod:`.plots`, matplotlib).

This layer knows models and datasets, not configurations or checkpoints (that is
:mod:`org_pyg.experiments.evaluate`). Names load on first use.
"""
from .._lazy import attach

_METRICS = ("DCRE_THRESHOLDS", "INVALID_DEPTH", "OUTLIER_THRESHOLD", "THRESHOLDS", "dcre",
            "dcre_batch", "dcre_summary", "pose_errors", "summarize", "threshold_key",
            "ErrorSummary", "constant_pose_errors")
_PLOTS = ("plot_trajectory", "shared_error_range", "plot_object_graph", "plot_error_cdf",
          "plot_training_curves", "read_metrics_log", "save_figure")
_PREDICT = ("Predictions", "Evaluation", "predict", "evaluate_predictions", "write_report")

__getattr__, __dir__, __all__ = attach(
    __name__, ("metrics", "depth", "prediction", "plots", "rio10_format"),
    {**{n: "metrics" for n in _METRICS}, **{n: "plots" for n in _PLOTS},
     **{n: "prediction" for n in _PREDICT},
     "read_rio10_poses": "rio10_format:read_poses",
     "write_rio10_poses": "rio10_format:write_poses",
     "rio10_frame_name": "rio10_format:frame_name"})
