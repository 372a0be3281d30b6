"""The mission log: the only TinyDB user in harvest.

One ``log.json`` per mission beside ``originals/`` and ``crops/``. Writes are atomic (temp file, fsync,
``os.replace``, one ``.bak`` kept) and happen under an inter-process lock, so the app and the CLI can
work on one mission at once; readers need no lock and always see a committed state.
"""

from harvest.store.log_file import StoreError
from harvest.store.mission import MissionStore, MissionView, Transaction
from harvest.store.schema import SCHEMA_VERSION

__all__ = ["SCHEMA_VERSION", "MissionStore", "MissionView", "StoreError", "Transaction"]
