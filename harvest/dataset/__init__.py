"""The dataset stage: frames and labels in (``ingest``), a training set out (``export_dataset``).

``ingest`` (harvest.dataset.ingest) imports a mission folder or a labelled image folder (YOLO, COCO,
VOC; harvest.dataset.label_formats reads them); ``export_dataset`` (harvest.dataset.export) writes the
reviewed labels as a YOLO dataset (harvest.dataset.export_yolo) or a COCO one (``format="coco"``,
harvest.dataset.export_coco), whole frames or tiles (harvest.dataset.export_tiles), each frame once
(harvest.dataset.export_once). ``label_boxes`` is the label rule: what a person made or confirmed.
"""

from harvest.dataset.export import ExportError, ExportOptions, ExportSummary, export_dataset, label_boxes
from harvest.dataset.ingest import IngestError, IngestSummary, ingest

__all__ = ["ExportError", "ExportOptions", "ExportSummary", "IngestError", "IngestSummary", "export_dataset",
           "ingest", "label_boxes"]
