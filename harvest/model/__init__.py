"""The model stage: train on an export, export for the drone, and the bundled models' builds.

``train_export`` (harvest.model.train) runs the Ultralytics trainer offline; ``export_model``
(harvest.model.export) writes ONNX / OpenVINO / NCNN with its card; harvest.model.sds builds the
real-footage model from the shared SeaDronesSee (``make model-sds``) on harvest.model.sds_split's grouped
split; harvest.model.demo builds the synthetic demo model (``make model``).
"""

from harvest.model.export import ExportResult, export_model
from harvest.model.train import TrainError, TrainOptions, TrainResult, train_export

__all__ = ["ExportResult", "TrainError", "TrainOptions", "TrainResult", "export_model", "train_export"]
