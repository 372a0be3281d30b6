"""The model card describes the weights it sits beside."""

from __future__ import annotations

import json


def test_the_card_metrics_are_those_of_the_epoch_the_weights_come_from(tiny_model):
    from harvest.onboard.detect import import_ultralytics

    import_ultralytics()
    from ultralytics.utils.patches import torch_load

    from harvest.model.train import _checkpoint_metrics

    card = json.loads(tiny_model.with_suffix(".json").read_text())
    stored = torch_load(str(tiny_model), map_location="cpu")["train_metrics"]
    assert set(_checkpoint_metrics(tiny_model)) == {"precision", "recall", "mAP50", "mAP50-95"}  # read, not the fallback
    assert card["metrics"] == {
        "precision": round(float(stored["metrics/precision(B)"]), 4),
        "recall": round(float(stored["metrics/recall(B)"]), 4),
        "mAP50": round(float(stored["metrics/mAP50(B)"]), 4),
        "mAP50-95": round(float(stored["metrics/mAP50-95(B)"]), 4),
    }


def _strings(value):
    if isinstance(value, dict):
        for v in value.values():
            yield from _strings(v)
    elif isinstance(value, list):
        for v in value:
            yield from _strings(v)
    elif isinstance(value, str):
        yield value


def test_bundled_cards_name_no_path_of_the_machine_that_built_them():
    from harvest.resources import bundled

    cards = sorted(bundled("models").glob("*.json"))
    assert cards
    for card in cards:
        absolute = [s for s in _strings(json.loads(card.read_text())) if s.startswith(("/", "~")) or s[1:3] == ":\\"]
        assert absolute == [], f"{card.name} names absolute paths: {absolute}"


def test_a_card_names_a_file_repo_relative_inside_the_clone_and_not_at_all_outside(tmp_path):
    from harvest.resources import SOURCE_ROOT, portable_path

    assert portable_path(SOURCE_ROOT / "models" / "harvest-sds.pt") == "models/harvest-sds.pt"
    assert portable_path(SOURCE_ROOT / "datasets" / "export" / ".." / "export") == "datasets/export"
    assert portable_path(tmp_path / "export") is None
