"""Where the catalogue is: a libpq connection URI, passed to libpq as it is, and where its password may not be.

Any URI libpq takes works, since harvest hands it over unchanged: a server over TCP
(``postgresql://harvest@db.example/harvest?sslmode=verify-full``), a Unix socket
(``postgresql://harvest@/harvest?host=/run/postgresql&port=5432``), a service (``postgresql:///?service=harvest``).
``sslmode``, ``sslrootcert`` and the rest pass through.

The password comes from where libpq looks for it: ``PGPASSWORD``, ``~/.pgpass`` (``PGPASSFILE``), a
service file (``PGSERVICEFILE``). A URL that holds one is refused when it was given on the command line
(:func:`refuse_password_in_argv`): anyone on the machine reads another user's arguments with ``ps``.
"""

from __future__ import annotations

from harvest.store.log_file import StoreError

SCHEMES = ("postgresql://", "postgres://")
APPLICATION_NAME = "harvest"


def is_catalogue_url(value) -> bool:
    """Whether a workspace (or a --to) names a catalogue rather than a folder."""
    return isinstance(value, str) and value.startswith(SCHEMES)


def _parts(url: str) -> dict[str, str]:
    from psycopg.conninfo import conninfo_to_dict

    try:
        return {k: str(v) for k, v in conninfo_to_dict(url).items() if v is not None}
    except Exception as exc:  # psycopg.ProgrammingError: libpq's own words on what is wrong
        raise StoreError(f"not a PostgreSQL connection URL ({_clean(str(exc))}); one looks like "
                         "postgresql://USER@HOST/DATABASE or postgresql://USER@/DATABASE?host=/socket/dir") from None


def _clean(message: str) -> str:
    return " ".join(message.split())


def has_password(url: str) -> bool:
    return bool(_parts(url).get("password"))


def refuse_password_in_argv(url: str, option: str) -> None:
    """StoreError when a URL given as ``option`` on the command line holds a password."""
    if has_password(url):
        raise StoreError(
            f"{option}: the URL holds a password, and a command's arguments are visible to everyone on this "
            "machine (ps, /proc/PID/cmdline); leave it out of the URL and put it in ~/.pgpass "
            "(host:port:database:user:password, mode 0600; PGPASSFILE names another file), a service file "
            "(PGSERVICEFILE, then ?service=NAME), or PGPASSWORD in the environment")


def describe(url: str) -> str:
    """The URL as it may be shown: without a password, whatever else it says."""
    from psycopg.conninfo import make_conninfo

    parts = _parts(url)
    if "password" not in parts:
        return url
    parts.pop("password")
    return make_conninfo(**parts)


def connect(url: str):
    """A psycopg 3 connection in autocommit mode: every transaction is an explicit ``conn.transaction()``
    block, so none is left open by a read. A failure is a StoreError naming the catalogue (never its password)."""
    import orjson
    import psycopg
    from psycopg.types.json import set_json_loads

    parts = _parts(url)
    try:
        conn = psycopg.connect(url, autocommit=True,
                               **({} if "application_name" in parts else {"application_name": APPLICATION_NAME}))
    except psycopg.OperationalError as exc:
        raise StoreError(f"cannot connect to the catalogue {describe(url)}: {_clean(str(exc))}") from None
    set_json_loads(orjson.loads, conn)  # the records' JSON: the folder's parser (harvest.store.log_file), 3x json's
    return conn
