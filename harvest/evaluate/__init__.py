"""The evaluation stage: a model against a mission's reviewed labels, with the merge studies.

``evaluate_models`` (harvest.evaluate.report) is the entry point; harvest.evaluate.metrics holds AP,
the confusion matrix and duplicates (pure numpy), harvest.evaluate.pass_study where tiled boxes come
from, harvest.evaluate.geometry_study the merged box's geometry by object size, and
harvest.evaluate.plots their pictures.
"""

from harvest.evaluate.report import EvaluateError, EvaluateOptions, evaluate_models, load_report

__all__ = ["EvaluateError", "EvaluateOptions", "evaluate_models", "load_report"]
