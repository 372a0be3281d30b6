"""The catalogue's tables, the schema-version table, and the ordered migrations between versions.

Everything lives in the schema ``harvest``, which the application role owns: an administrator creates
the database and that schema (README "Many ground stations"), and the first ``harvest sync`` into it
creates the tables. The role needs no other right, and is no superuser.

``harvest.schema_version`` holds one row per migration applied. :data:`MIGRATIONS` maps a version to
the statements that bring the catalogue from the version before to it; they run in order, each
version in one transaction with its row, under an advisory lock, so two stations syncing into a new
catalogue at once migrate it once. A catalogue at a version newer than this harvest knows is refused,
whoever asks: an older harvest would write rows the newer one's rules do not expect.

Version 2 (reviews in the catalogue): the table ``claims`` (harvest.store.pg.claims) and ``frames.changed``,
the version that last wrote a frame, by which a view reads again only the digest rows written since
(harvest.store.pg.view). Each migration is self-contained: it names only what it adds.

Why the records are JSON (``doc``) beside a few columns: the records are ``harvest.types``' own
plain-JSON round trips, written and read by ``to_doc`` / ``from_doc`` as on a folder, so a field a
newer harvest adds survives an older one; the columns (kind, status, class) are what queries filter on.
"""

from __future__ import annotations

from harvest import __version__
from harvest.store.log_file import StoreError

SCHEMA = "harvest"
SCHEMA_VERSION = 3
LOCK_KEY = 0x68617276  # "harv": pg_advisory_xact_lock while the schema is made or migrated

_V1 = [
    """CREATE TABLE harvest.settings (key text PRIMARY KEY, value text NOT NULL)""",
    """CREATE TABLE harvest.missions (
        mission_id bigserial PRIMARY KEY,
        name text NOT NULL UNIQUE CHECK (length(name) BETWEEN 1 AND 512),
        record jsonb NOT NULL,
        skipped jsonb NOT NULL DEFAULT '[]',
        version bigint NOT NULL DEFAULT 0,
        created timestamptz NOT NULL DEFAULT now())""",
    """CREATE TABLE harvest.sources (
        source_id bigserial PRIMARY KEY,
        mission_id bigint NOT NULL REFERENCES harvest.missions,
        station text NOT NULL,
        folder text NOT NULL,
        log_id text,
        commit_taken bigint,
        synced_at timestamptz,
        UNIQUE (mission_id, station, folder))""",
    """CREATE TABLE harvest.source_blocks (
        source_id bigint NOT NULL REFERENCES harvest.sources ON DELETE CASCADE,
        kind text NOT NULL CHECK (kind IN ('frames', 'events')),
        number integer NOT NULL,
        file text NOT NULL,
        PRIMARY KEY (source_id, kind, number))""",
    """CREATE TABLE harvest.originals (
        sha256 text PRIMARY KEY CHECK (sha256 ~ '^[0-9a-f]{64}$'),
        path text NOT NULL,
        size bigint NOT NULL,
        arrived timestamptz NOT NULL DEFAULT now())""",
    """CREATE TABLE harvest.frames (
        mission_id bigint NOT NULL REFERENCES harvest.missions,
        frame_id text NOT NULL,
        source_id bigint NOT NULL REFERENCES harvest.sources,
        place bigint NOT NULL,
        status text NOT NULL,
        doc jsonb NOT NULL,
        digest jsonb NOT NULL,
        last_event text,
        PRIMARY KEY (mission_id, frame_id))""",
    """COMMENT ON COLUMN harvest.frames.place IS 'its place in the recording order of the folder that brought it (source_id)'""",
    """CREATE INDEX frames_in_order ON harvest.frames (mission_id, source_id, place)""",
    """CREATE TABLE harvest.detections (
        mission_id bigint NOT NULL,
        det_id text NOT NULL,
        frame_id text NOT NULL,
        seq bigserial,
        kind text NOT NULL,
        status text NOT NULL,
        class_name text NOT NULL,
        doc jsonb,
        last_event text,
        PRIMARY KEY (mission_id, det_id),
        FOREIGN KEY (mission_id, frame_id) REFERENCES harvest.frames)""",
    """COMMENT ON COLUMN harvest.detections.doc IS 'NULL: removed by the event last_event (an undone drawn box)'""",
    """CREATE INDEX detections_of_frame ON harvest.detections (mission_id, frame_id, seq)""",
    """CREATE TABLE harvest.events (
        mission_id bigint NOT NULL REFERENCES harvest.missions,
        event_id text NOT NULL,
        seq bigserial,
        state text NOT NULL CHECK (state IN ('applied', 'already', 'conflict')),
        action text,
        user_name text NOT NULL,
        at text,
        undoes text,
        source_id bigint REFERENCES harvest.sources,
        doc jsonb NOT NULL,
        PRIMARY KEY (mission_id, event_id))""",
    """CREATE INDEX events_in_order ON harvest.events (mission_id, seq)""",
    """CREATE TABLE harvest.conflicts (
        conflict_id bigserial PRIMARY KEY,
        mission_id bigint NOT NULL,
        event_id text NOT NULL,
        record text NOT NULL CHECK (record IN ('detection', 'frame')),
        record_id text NOT NULL,
        user_name text NOT NULL,
        seen jsonb,
        wanted jsonb,
        current jsonb,
        current_event text,
        current_user_name text NOT NULL,
        source_id bigint REFERENCES harvest.sources,
        found timestamptz NOT NULL DEFAULT now(),
        UNIQUE (mission_id, event_id, record_id),
        FOREIGN KEY (mission_id, event_id) REFERENCES harvest.events)""",
    """CREATE FUNCTION harvest.append_only() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN RAISE EXCEPTION 'harvest.% is append-only: % refused', TG_TABLE_NAME, TG_OP; END $$""",
    """CREATE TRIGGER events_append_only BEFORE UPDATE OR DELETE ON harvest.events
        FOR EACH ROW EXECUTE FUNCTION harvest.append_only()""",
    """CREATE TRIGGER conflicts_append_only BEFORE UPDATE OR DELETE ON harvest.conflicts
        FOR EACH ROW EXECUTE FUNCTION harvest.append_only()""",
]

_V2 = [  # reviews in the catalogue (harvest.store.pg.transaction, .claims)
    """CREATE TABLE harvest.claims (
        mission_id bigint NOT NULL REFERENCES harvest.missions,
        frame_id text NOT NULL,
        user_name text NOT NULL,
        until double precision NOT NULL,
        PRIMARY KEY (mission_id, frame_id),
        UNIQUE (mission_id, user_name))""",
    """COMMENT ON TABLE harvest.claims IS 'which reviewer works on which frame (harvest.store.claims): one row a frame, one a user; until: epoch seconds'""",
    """ALTER TABLE harvest.frames ADD COLUMN changed bigint NOT NULL DEFAULT 0""",
    """COMMENT ON COLUMN harvest.frames.changed IS 'the mission version whose transaction last wrote the frame or its digest: a view refreshes only these'""",
    """CREATE INDEX frames_changed ON harvest.frames (mission_id, changed)""",
]


_ACCOUNTS = [
    # the review app's accounts, as accounts.json holds them: Argon2id hashes only (harvest.accounts checks
    # the rules; the columns refuse what no harvest writes). The cookie secret is harvest.settings' cookie_key,
    # and accounts_version there rises with every change, so an app server sees a change with one query
    """CREATE TABLE harvest.accounts (
        name text PRIMARY KEY CHECK (length(name) BETWEEN 1 AND 32),
        role text NOT NULL CHECK (role IN ('viewer', 'reviewer', 'admin')),
        hash text NOT NULL CHECK (hash LIKE '$argon2%'),
        created text NOT NULL DEFAULT '')""",
    # the login throttle's counts (harvest.login): one row a failed (or being checked) try, per account and
    # per client address; at is the throttle's clock (seconds since the epoch), so every app server counts
    # the same tries and a restart forgets none
    """CREATE TABLE harvest.login_failures (
        seq bigserial PRIMARY KEY,
        kind text NOT NULL CHECK (kind IN ('account', 'address')),
        key text NOT NULL,
        at double precision NOT NULL)""",
    """CREATE INDEX login_failures_of_key ON harvest.login_failures (kind, key, at)""",
    """CREATE INDEX login_failures_by_age ON harvest.login_failures (at)""",
    """CREATE TABLE harvest.login_blocks (
        kind text NOT NULL CHECK (kind IN ('account', 'address')),
        key text NOT NULL,
        until double precision NOT NULL,
        PRIMARY KEY (kind, key))""",
    # what logins.log holds beside an accounts file: every failed or throttled login
    """CREATE TABLE harvest.login_log (
        seq bigserial PRIMARY KEY,
        at timestamptz NOT NULL DEFAULT now(),
        account text NOT NULL,
        address text,
        outcome text NOT NULL,
        server text NOT NULL)""",
]

MIGRATIONS: dict[int, list[str]] = {1: _V1, 2: _V2, 3: _ACCOUNTS}
"""version -> the statements that bring the catalogue from version - 1 to it, in order."""

_VERSION_TABLE = """CREATE TABLE IF NOT EXISTS harvest.schema_version (
    version integer NOT NULL PRIMARY KEY, applied timestamptz NOT NULL DEFAULT now(), by_harvest text NOT NULL)"""


def _newer(found: int, where: str) -> StoreError:
    return StoreError(
        f"the catalogue {where} is at schema version {found}, made by a newer harvest; this harvest "
        f"({__version__}) knows versions up to {SCHEMA_VERSION} and would write what the newer one does not "
        "expect, so it changes nothing there: upgrade harvest on this station (pip install -U 'uav-harvest[pg]')")


def _schema_exists(conn) -> bool:
    return conn.execute("SELECT 1 FROM pg_namespace WHERE nspname = %s", [SCHEMA]).fetchone() is not None


def _version_table_exists(conn) -> bool:
    return conn.execute("SELECT to_regclass(%s) IS NOT NULL", [f"{SCHEMA}.schema_version"]).fetchone()[0]


def current_version(conn) -> int:
    """The catalogue's schema version; 0 where it has no tables yet."""
    if not _version_table_exists(conn):
        return 0
    return conn.execute("SELECT coalesce(max(version), 0) FROM harvest.schema_version").fetchone()[0]


def check_schema(conn, where: str) -> None:
    """For readers: the catalogue exists and is at this harvest's version (a reader never migrates)."""
    found = current_version(conn)
    if found > SCHEMA_VERSION:
        raise _newer(found, where)
    if found == 0:
        raise StoreError(f"{where} holds no harvest catalogue yet: `harvest sync MISSION_DIR --to URL --files DIR` "
                         "makes one")
    if found < SCHEMA_VERSION:
        raise StoreError(f"the catalogue {where} is at schema version {found}; this harvest needs {SCHEMA_VERSION}: "
                         "a `harvest sync` into it brings it up to date")


def ensure_schema(conn, where: str) -> int:
    """Create or migrate the catalogue's tables (in the schema ``harvest``) up to SCHEMA_VERSION;
    refuse a newer one. Returns the version found before (0: it was empty)."""
    import psycopg

    user = conn.execute("SELECT current_user").fetchone()[0]
    with conn.transaction():
        conn.execute("SELECT pg_advisory_xact_lock(%s)", [LOCK_KEY])
        if not _schema_exists(conn):
            try:
                with conn.transaction():
                    conn.execute("CREATE SCHEMA harvest")
            except psycopg.errors.InsufficientPrivilege:
                raise StoreError(f"{where} has no schema harvest, and {user} may not create one: ask the database's "
                                 f"owner to run CREATE SCHEMA harvest AUTHORIZATION {user}") from None
        try:
            found = current_version(conn)
            if found > SCHEMA_VERSION:
                raise _newer(found, where)
            if found < SCHEMA_VERSION:
                conn.execute(_VERSION_TABLE)
            for version in range(found + 1, SCHEMA_VERSION + 1):
                for statement in MIGRATIONS[version]:
                    conn.execute(statement)
                conn.execute("INSERT INTO harvest.schema_version (version, by_harvest) VALUES (%s, %s)",
                             [version, __version__])
        except psycopg.errors.InsufficientPrivilege as exc:
            raise StoreError(f"{where}: {user} may not create harvest's tables ({' '.join(str(exc).split())}): "
                             f"the schema harvest must be owned by it (ALTER SCHEMA harvest OWNER TO {user})") from None
    return found
