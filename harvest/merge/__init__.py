"""The merge filter: the boxes a low-confidence detector fires on one object become one box.

``merge_boxes`` (harvest.merge.filter) is the filter; harvest.merge.graph finds its clusters,
harvest.merge.box_rules makes each cluster's box (``--merge-box``), harvest.merge.reference is the
paper's loop written plainly (the tests' oracle), and ``merge_prediction_files`` runs the filter over
YOLO prediction files (``harvest merge``). Pure numpy: nothing here reads a model or a mission.
"""

from harvest.merge.box_rules import BOX_RULES, DEFAULT_BOX_RULE
from harvest.merge.filter import Merged, merge_boxes
from harvest.merge.prediction_files import MergeFilesReport, merge_prediction_files
from harvest.merge.reference import merge_reference

__all__ = ["BOX_RULES", "DEFAULT_BOX_RULE", "MergeFilesReport", "Merged", "merge_boxes", "merge_prediction_files",
           "merge_reference"]
