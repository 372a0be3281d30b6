"""The SQL of a sync: reads under row locks and writes of the catalogue's records, each a parameterised
statement (every value a parameter, never in the SQL text; names and text from a mission, a class or
a user are data whatever quotes, semicolons or ``%s`` they hold).

Rows are locked and written in one order by every sync (frames, then detections; each by id, but new
detections in their folder's order, which every copy of a folder shares and a frame's boxes keep), so two
stations' syncs of one mission wait for each other rather than deadlock, as far as the order can see to it
(the server breaks what is left, and the sync runs that batch again).

The caller (harvest.store.pg.sync) holds the transaction; these only run statements in it.
"""

from __future__ import annotations

from pathlib import Path

from psycopg.types.json import Jsonb

from harvest.accounts import event_user
from harvest.store.log_file import StoreError
from harvest.store.pg.filestore import Arrived, FileStore
from harvest.store.pg.rules import Row
from harvest.store.segments import Block


# --- the catalogue's own settings, missions and sources ---------------------------------------------------
def file_store(conn, files: str | Path | None, where: str) -> FileStore:
    """The catalogue's file store: the one it remembers, or ``files`` on the first sync (then remembered).
    A first sync without it, or a later one naming another folder, is refused, saying what to do."""
    row = conn.execute("SELECT value FROM harvest.settings WHERE key = %s", ["files"]).fetchone()
    if row is None:
        if files is None:
            raise StoreError(f"the catalogue {where} has no file store yet, where the originals of its frames go: "
                             "add --files DIR (a folder every station and app server reaches at the same path, "
                             "such as a shared mount); the catalogue remembers it, so later syncs leave it out")
        store = FileStore(Path(files).resolve())
        store.check()
        with conn.transaction():
            conn.execute("INSERT INTO harvest.settings (key, value) VALUES (%s, %s) ON CONFLICT (key) DO NOTHING",
                         ["files", str(store.root)])
            row = conn.execute("SELECT value FROM harvest.settings WHERE key = %s", ["files"]).fetchone()
    kept = Path(row[0])
    if files is not None and Path(files).resolve() != kept:
        raise StoreError(f"the catalogue {where} keeps its originals in {kept} (named by its first sync), not "
                         f"{Path(files).resolve()}: leave --files out, or reach {kept} from this station")
    store = FileStore(kept)
    store.check()
    return store


def register(conn, view, station: str, folder: str) -> tuple[int, int, bool]:
    """The mission (by its name) and this folder's source row, made when new: (mission id, source id,
    whether the mission is new to the catalogue)."""
    with conn.transaction():
        row = conn.execute("SELECT mission_id FROM harvest.missions WHERE name = %s", [view.name]).fetchone()
        new = row is None
        if new:
            conn.execute("INSERT INTO harvest.missions (name, record, skipped) VALUES (%s, %s, %s) "
                         "ON CONFLICT (name) DO NOTHING", [view.name, Jsonb(view.mission), Jsonb(view.skipped())])
            row = conn.execute("SELECT mission_id FROM harvest.missions WHERE name = %s", [view.name]).fetchone()
        conn.execute("INSERT INTO harvest.sources (mission_id, station, folder) VALUES (%s, %s, %s) "
                     "ON CONFLICT (mission_id, station, folder) DO NOTHING", [row[0], station, folder])
        source = conn.execute("SELECT source_id FROM harvest.sources WHERE mission_id = %s AND station = %s "
                              "AND folder = %s", [row[0], station, folder]).fetchone()[0]
    return row[0], source, new


def source_state(conn, source: int) -> tuple[str | None, int | None]:
    return tuple(conn.execute("SELECT log_id, commit_taken FROM harvest.sources WHERE source_id = %s",
                              [source]).fetchone())


def reset_source(conn, source: int, log_id: str) -> None:
    with conn.transaction():
        conn.execute("DELETE FROM harvest.source_blocks WHERE source_id = %s", [source])
        conn.execute("UPDATE harvest.sources SET log_id = %s, commit_taken = NULL WHERE source_id = %s",
                     [log_id, source])


def taken_blocks(conn, source: int) -> dict[tuple[str, int], str]:
    rows = conn.execute("SELECT kind, number, file FROM harvest.source_blocks WHERE source_id = %s", [source])
    return {(kind, number): file for kind, number, file in rows}


def mark_taken(conn, source: int, kind: str, number: int, file: str) -> None:
    conn.execute("INSERT INTO harvest.source_blocks (source_id, kind, number, file) VALUES (%s, %s, %s, %s) "
                 "ON CONFLICT (source_id, kind, number) DO UPDATE SET file = EXCLUDED.file",
                 [source, kind, number, file])


def finish(conn, mission: int, source: int, view, commit: int | None) -> None:
    """The mission record as this folder has it (its runs, model, parameters: the last sync's) over the
    catalogue's: a key the folder has is the folder's, one only the catalogue wrote (its ``tracks`` note,
    made when its tracks were linked there) stays; and the commit taken (None: something was not taken,
    so the next run looks at the blocks again)."""
    with conn.transaction():
        conn.execute("UPDATE harvest.missions SET record = record || %s, skipped = %s WHERE mission_id = %s "
                     "AND (record || %s <> record OR skipped <> %s)",
                     [Jsonb(view.mission), Jsonb(view.skipped()), mission, Jsonb(view.mission), Jsonb(view.skipped())])
        conn.execute("UPDATE harvest.sources SET commit_taken = %s, synced_at = now() WHERE source_id = %s",
                     [commit, source])


def bump(conn, mission: int) -> int:
    """A new state of the mission: views cached by version are read again. Returns the new version.
    The mission's row stays locked until the transaction ends, so versions are handed out in the order
    their transactions commit: a view at version v has seen every frame stamped v or lower."""
    return conn.execute("UPDATE harvest.missions SET version = version + 1 WHERE mission_id = %s RETURNING version",
                        [mission]).fetchone()[0]


def open_conflicts(conn, mission: int, source: int) -> int:
    return conn.execute("SELECT count(*) FROM harvest.conflicts WHERE mission_id = %s AND source_id = %s",
                        [mission, source]).fetchone()[0]


# --- records ------------------------------------------------------------------------------------------
def known_frames(conn, mission: int, ids: set[str]) -> set[str]:
    if not ids:
        return set()
    rows = conn.execute("SELECT frame_id FROM harvest.frames WHERE mission_id = %s AND frame_id = ANY(%s)",
                        [mission, sorted(ids)])
    return {r[0] for r in rows}


def known_originals(conn, shas: set[str]) -> set[str]:
    if not shas:
        return set()
    rows = conn.execute("SELECT sha256 FROM harvest.originals WHERE sha256 = ANY(%s)", [sorted(shas)])
    return {r[0] for r in rows}


def insert_originals(conn, arrived: list[Arrived]) -> None:
    if arrived:
        conn.cursor().executemany(
            "INSERT INTO harvest.originals (sha256, path, size) VALUES (%s, %s, %s) ON CONFLICT (sha256) DO NOTHING",
            [(a.sha256, a.path, a.size) for a in sorted(arrived, key=lambda a: a.sha256)])


def frame_rows(conn, mission: int, ids: set[str]) -> dict[str, Row]:
    """The catalogue's frames of ``ids``, locked until the transaction ends (in id order: two syncs lock alike)."""
    if not ids:
        return {}
    rows = conn.execute("SELECT frame_id, doc, last_event, source_id FROM harvest.frames WHERE mission_id = %s "
                        "AND frame_id = ANY(%s) ORDER BY frame_id FOR UPDATE", [mission, sorted(ids)])
    return {fid: Row(doc, last, source) for fid, doc, last, source in rows}


def detection_rows(conn, mission: int, ids: set[str]) -> dict[str, Row]:
    if not ids:
        return {}
    rows = conn.execute("SELECT det_id, doc, last_event FROM harvest.detections WHERE mission_id = %s "
                        "AND det_id = ANY(%s) ORDER BY det_id FOR UPDATE", [mission, sorted(ids)])
    return {det_id: Row(doc, last) for det_id, doc, last in rows}


def insert_frames(conn, mission: int, source: int, docs: list[tuple[int, dict]], last_of) -> None:
    """New frames, each with its place in the folder's recording order."""
    if docs:
        conn.cursor().executemany(
            "INSERT INTO harvest.frames (mission_id, frame_id, status, doc, digest, last_event, source_id, place) "
            "VALUES (%s, %s, %s, %s, %s, %s, %s, %s) ON CONFLICT (mission_id, frame_id) DO NOTHING",
            [(mission, d["frame_id"], d["status"], Jsonb(d), Jsonb({}), last_of(d["frame_id"]), source, place)
             for place, d in sorted(docs, key=lambda pd: pd[1]["frame_id"])])


def update_frames(conn, mission: int, rows: dict[str, Row]) -> None:
    if rows:
        conn.cursor().executemany(
            "UPDATE harvest.frames SET doc = %s, status = %s, last_event = %s WHERE mission_id = %s AND frame_id = %s",
            [(Jsonb(r.doc), r.doc["status"], r.last_event, mission, fid) for fid, r in sorted(rows.items())])


def insert_detections(conn, mission: int, docs: list[dict], last_of) -> None:
    if docs:
        conn.cursor().executemany(
            "INSERT INTO harvest.detections (mission_id, det_id, frame_id, kind, status, class_name, doc, last_event) "
            "VALUES (%s, %s, %s, %s, %s, %s, %s, %s) ON CONFLICT (mission_id, det_id) DO NOTHING",
            [(mission, d["det_id"], d["frame_id"], d["kind"], d["status"], d["class_name"], Jsonb(d),
              last_of(d["det_id"])) for d in docs])  # in the folder's order: a frame's boxes read back in it


def update_detections(conn, mission: int, rows: dict[str, Row]) -> None:
    """Changed detections; a tombstone (doc None: removed by its last event) keeps its other columns."""
    live = [(Jsonb(r.doc), r.doc["frame_id"], r.doc["kind"], r.doc["status"], r.doc["class_name"], r.last_event,
             mission, det_id) for det_id, r in sorted(rows.items()) if r.doc is not None]
    gone = [(r.last_event, mission, det_id) for det_id, r in sorted(rows.items()) if r.doc is None]
    cur = conn.cursor()
    if live:
        cur.executemany("UPDATE harvest.detections SET doc = %s, frame_id = %s, kind = %s, status = %s, "
                        "class_name = %s, last_event = %s WHERE mission_id = %s AND det_id = %s", live)
    if gone:
        cur.executemany("UPDATE harvest.detections SET doc = NULL, last_event = %s WHERE mission_id = %s "
                        "AND det_id = %s", gone)


def refresh_digests(conn, mission: int, frame_ids: set[str], version: int) -> None:
    """The review queue's digest rows of the frames whose records changed, made by the folder's own rule
    (harvest.store.segments.Block.digest) from what the catalogue now holds, stamped with the mission's
    new ``version`` (:func:`bump`), so a view of an older version reads only these rows again."""
    if not frame_ids:
        return
    ids = sorted(frame_ids)
    rows = conn.execute(  # the frames' records, then their open boxes in order: one round trip
        "SELECT 0, 0::bigint, doc FROM harvest.frames WHERE mission_id = %s AND frame_id = ANY(%s) UNION ALL "
        "SELECT 1, seq, doc FROM harvest.detections WHERE mission_id = %s AND frame_id = ANY(%s) AND doc IS NOT NULL "
        "ORDER BY 1, 2", [mission, ids, mission, ids]).fetchall()
    frames = [doc for k, _, doc in rows if k == 0]
    dets = [doc for k, _, doc in rows if k == 1]
    block = Block({"frames": {str(i + 1): doc for i, doc in enumerate(frames)},
                   "detections": {str(i + 1): doc for i, doc in enumerate(dets)}})
    conn.cursor().executemany(
        "UPDATE harvest.frames SET digest = %s, changed = %s WHERE mission_id = %s AND frame_id = %s",
        [(Jsonb(row), version, mission, row["frame_id"]) for row in sorted(block.digest(), key=lambda r: r["frame_id"])])


# --- events and conflicts -------------------------------------------------------------------------------
def known_events(conn, mission: int, ids: list[str]) -> set[str]:
    if not ids:
        return set()
    rows = conn.execute("SELECT event_id FROM harvest.events WHERE mission_id = %s AND event_id = ANY(%s)",
                        [mission, ids])
    return {r[0] for r in rows}


def insert_events(conn, mission: int, source: int | None, events: list[dict], states: list[str]) -> None:
    """Events the catalogue took, in order (``source``: the folder they came from; None: a review made in
    the catalogue itself, harvest.store.pg.transaction)."""
    conn.cursor().executemany(
        "INSERT INTO harvest.events (mission_id, event_id, state, action, user_name, at, undoes, source_id, doc) "
        "VALUES (%s, %s, %s, %s, %s, %s, %s, %s, %s) ON CONFLICT (mission_id, event_id) DO NOTHING",
        [(mission, e["event_id"], state, e.get("action"), event_user(e), e.get("at"), e.get("undoes"), source, Jsonb(e))
         for e, state in zip(events, states, strict=True)])


def conflicted_events(conn, mission: int) -> set[str]:
    rows = conn.execute("SELECT event_id FROM harvest.events WHERE mission_id = %s AND state = %s", [mission, "conflict"])
    return {r[0] for r in rows}


def event_users(conn, mission: int, ids: set[str]) -> dict[str, tuple[str, str | None, str | None]]:
    """event id -> (user, action, at), for naming who made the catalogue's side of a conflict."""
    if not ids:
        return {}
    rows = conn.execute("SELECT event_id, user_name, action, at FROM harvest.events WHERE mission_id = %s "
                        "AND event_id = ANY(%s)", [mission, sorted(ids)])
    return {eid: (user, action, at) for eid, user, action, at in rows}


def insert_conflicts(conn, mission: int, source: int, rows: list[tuple]) -> None:
    conn.cursor().executemany(
        "INSERT INTO harvest.conflicts (mission_id, event_id, record, record_id, user_name, seen, wanted, current, "
        "current_event, current_user_name, source_id) VALUES (%s, %s, %s, %s, %s, %s, %s, %s, %s, %s, %s) "
        "ON CONFLICT (mission_id, event_id, record_id) DO NOTHING",
        [(mission, eid, kind, rid, user, _json(seen), _json(wanted), _json(current), cur_event, cur_user, source)
         for eid, kind, rid, user, seen, wanted, current, cur_event, cur_user in rows])


def _json(doc):
    """A record as jsonb, or SQL NULL for none (not JSON's null)."""
    return None if doc is None else Jsonb(doc)
