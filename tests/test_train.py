"""The model card describes the weights it sits beside."""

from __future__ import annotations

import json


def test_the_card_metrics_are_those_of_the_epoch_the_weights_come_from(tiny_model):
    from harvest.detect import import_ultralytics

    import_ultralytics()
    from ultralytics.utils.patches import torch_load

    from harvest.train import _checkpoint_metrics

    card = json.loads(tiny_model.with_suffix(".json").read_text())
    stored = torch_load(str(tiny_model), map_location="cpu")["train_metrics"]
    assert set(_checkpoint_metrics(tiny_model)) == {"precision", "recall", "mAP50", "mAP50-95"}  # read, not the fallback
    assert card["metrics"] == {
        "precision": round(float(stored["metrics/precision(B)"]), 4),
        "recall": round(float(stored["metrics/recall(B)"]), 4),
        "mAP50": round(float(stored["metrics/mAP50(B)"]), 4),
        "mAP50-95": round(float(stored["metrics/mAP50-95(B)"]), 4),
    }
