"""What a mission learns of the runs that recorded it: the model and parameters, each run's counts.

A new mission is opened or created here (``open_or_create``, also for ingest), learns its model
before the first frame goes in (``note_model``), and gains one ``runs`` entry per recording that
changed anything (``note_run``), so an operator can tell which model and settings made each box.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from harvest.store import MissionStore, StoreError
from harvest.store.mission import utc_now

if TYPE_CHECKING:
    from harvest.onboard.options import RecordOptions, RecordSummary


def _run_info(detector, options: RecordOptions) -> dict:
    return {
        "model": {
            "path": str(getattr(detector, "path", "")),
            "sha256": getattr(detector, "sha256", None),
            "names": list(detector.names),
        },
        "parameters": {
            "conf": options.conf,
            "imgsz": options.imgsz,
            "merge": {"threshold": options.merge_threshold, "metric": options.metric, "box": options.box_rule},
            "every": options.every,
            "crops": options.crops,
            "decoded_at_least": options.decode_at_least,  # None: frames decoded whole
            **({"tiles": {"tile": options.tile, "overlap": options.tile_overlap, "full_frame": options.full_frame,
                          "tile_imgsz": options.tile_imgsz or options.tile}} if options.tile else {}),
        },
    }


def note_model(store: MissionStore, detector, options: RecordOptions) -> None:
    """A new mission learns its model and parameters before the first frame goes in."""
    if "model" in store.view().mission:
        return
    with store.transaction() as tx:
        if "model" not in tx.mission:
            tx.update_mission(**_run_info(detector, options))


def note_run(store: MissionStore, detector, options: RecordOptions, source: str, summary: RecordSummary) -> None:
    """Append this run to the mission's ``runs`` when it changed anything (a re-run adds nothing)."""
    if not (summary.frames or summary.skipped):
        return
    run = {"finished": utc_now(), "source": source, **_run_info(detector, options),
           "frames": summary.frames, "raw": summary.raw, "merged": summary.merged, "skipped": len(summary.skipped)}
    with store.transaction() as tx:
        tx.update_mission(runs=[*tx.mission.get("runs", []), run])


def open_or_create(mission_root: Path, **fields) -> MissionStore:
    if (mission_root / MissionStore.LOG_NAME).exists():
        return MissionStore.open(mission_root)
    try:
        return MissionStore.create(mission_root, **fields)
    except StoreError:
        return MissionStore.open(mission_root)  # created by a concurrent process


def recorded_by(mission: dict, recorded_at: str | None) -> dict | None:
    """The model (sha256, file name) and merge rule of the run that recorded a frame at ``recorded_at``:
    the first run that finished at or after it (a mission can hold several), else the mission's model
    (a run still going, or killed before its note). None for a mission no model recorded (ingested)."""
    runs = mission.get("runs") or []
    run = next((r for r in runs if recorded_at and r.get("finished", "") >= recorded_at), None)
    source = run or (mission if "model" in mission else None)
    if source is None:
        return None
    model = source.get("model") or {}
    merge = (source.get("parameters") or {}).get("merge") or {}
    return {"sha256": model.get("sha256"), "model": Path(str(model.get("path", ""))).name or None,
            "merge_box": merge.get("box")}
