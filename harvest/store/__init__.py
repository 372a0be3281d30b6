"""The mission log: the only TinyDB user in harvest.

Per mission, beside ``originals/`` and ``crops/``: ``log.json``, a small manifest, and ``log/``, the
frames and detections in blocks (harvest.store.segments). A commit writes the changed blocks under new
names, then renames the manifest over the old one (atomic; the previous one kept as ``.bak``), under an
inter-process lock, so the app, the notebook and the CLI can work on one mission at once; readers
need no lock and always see a committed state. Reads hand back ``harvest.types`` records.
"""

from harvest.store.log_file import StoreError
from harvest.store.mission import MissionStore, MissionView, Transaction
from harvest.store.schema import SCHEMA_VERSION

__all__ = ["SCHEMA_VERSION", "MissionStore", "MissionView", "StoreError", "Transaction"]
