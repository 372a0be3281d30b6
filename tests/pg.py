"""A real PostgreSQL server for the tests: a cluster made in a temporary folder, on a Unix socket in that
folder and a free loopback port, stopped at the end whatever the tests did.

Why a real one: the catalogue's promises (every value a parameter, row locks, one transaction per
batch, a schema owned by a role that is no superuser) are the server's behaviour, which no mock has.

* The server refuses to run as root, so as root the cluster belongs to the ``postgres`` system user
  and initdb, postgres and pg_ctl run as it (``subprocess`` drops to it in the child: no ``su`` or
  ``runuser`` process stays between us and the server). As anyone else they run as that user.
* ``postgres`` leads its own process group; :meth:`PgServer.stop` asks ``pg_ctl stop -m fast`` and,
  if the server is still there after it, kills the whole group, then checks that nothing is left.
* Passwords are never on a command line: the superuser's goes to initdb in a file (``--pwfile``), the
  application role's reaches clients through a ``.pgpass`` file (``PGPASSFILE``), as a station's would.
* No PostgreSQL here: :func:`find_bin` says what to install (``make test`` installs it as root).
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import secrets
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

APP_ROLE = "harvest_app"
INSTALL_HINT = ("PostgreSQL's server is not installed (initdb, pg_ctl, postgres): install it with "
                "`apt-get install -y postgresql` (Debian/Ubuntu; `make test` does this as root), or put "
                "its bin/ folder on PATH")


def find_bin() -> Path | None:
    """The folder of initdb / pg_ctl / postgres: on PATH, else Debian's /usr/lib/postgresql/<v>/bin (newest)."""
    found = shutil.which("initdb")
    if found and shutil.which("pg_ctl") and shutil.which("postgres"):
        return Path(found).parent
    for folder in sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(p.split("/")[-2]), reverse=True):
        if all((Path(folder) / b).is_file() for b in ("initdb", "pg_ctl", "postgres")):
            return Path(folder)
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class PgServer:
    """One cluster: ``start()`` makes and starts it, ``stop()`` ends it and removes its folder."""

    def __init__(self, bin_dir: Path, settings: dict[str, str] | None = None):
        self.bin = bin_dir
        self.settings = {"max_connections": "40", "shared_buffers": "32MB", **(settings or {})}  # a bench's own
        self.as_root = os.geteuid() == 0
        if self.as_root:
            try:
                entry = pwd.getpwnam("postgres")
            except KeyError:
                raise RuntimeError("running as root, and there is no `postgres` system user for the server "
                                   "(the server refuses root): install the postgresql package") from None
            self.uid, self.gid = entry.pw_uid, entry.pw_gid
        else:
            self.uid, self.gid = os.geteuid(), os.getegid()
        self.base = Path(tempfile.mkdtemp(prefix="harvest-pg-"))  # short: a socket path has ~100 bytes
        self.data = self.base / "data"
        self.socket_dir = self.base
        self.port = 0
        self.superuser_password = secrets.token_urlsafe(24)
        self.app_password = secrets.token_urlsafe(24)
        self.proc: subprocess.Popen | None = None
        self.pgpass = self.base / "client" / "pgpass"

    # --- processes run as the cluster's owner --------------------------------------------------------------
    def _as_owner(self) -> dict:
        return {"user": self.uid, "group": self.gid, "extra_groups": []} if self.as_root else {}

    def _run(self, *argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
        return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=self.base,
                              env={**os.environ, "LC_ALL": "C.UTF-8"}, **self._as_owner())

    def start(self) -> PgServer:
        os.chmod(self.base, 0o700)
        os.chown(self.base, self.uid, self.gid)
        pwfile = self.base / "superuser.pw"
        pwfile.write_text(self.superuser_password + "\n")
        os.chmod(pwfile, 0o600)
        os.chown(pwfile, self.uid, self.gid)
        done = self._run(str(self.bin / "initdb"), "-D", str(self.data), "-U", "postgres", "--pwfile", str(pwfile),
                         "--auth=scram-sha-256", "-E", "UTF8", "--no-locale", "--no-sync")
        pwfile.unlink()
        if done.returncode:
            raise RuntimeError(f"initdb failed ({done.returncode}): {done.stderr.strip() or done.stdout.strip()}")
        last = ""
        for _ in range(5):  # a port taken between free_port() and the server's bind: another one
            self.port = free_port()
            log = open(self.base / "server.log", "ab")  # noqa: SIM115 (the server writes it while it runs)
            self.proc = subprocess.Popen(
                [str(self.bin / "postgres"), "-D", str(self.data), "-k", str(self.socket_dir), "-p", str(self.port),
                 "-c", "listen_addresses=127.0.0.1", *(a for k, v in self.settings.items() for a in ("-c", f"{k}={v}"))],
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=self.base, **self._as_owner())
            log.close()
            if self._wait_ready():
                self._client_files()
                self.admin("CREATE ROLE {i0} LOGIN NOSUPERUSER NOCREATEDB NOCREATEROLE PASSWORD {l0}",
                           ids=[APP_ROLE], literals=[self.app_password])
                return self
            last = (self.base / "server.log").read_text(errors="replace")[-2000:]
            self.stop(remove=False)
        raise RuntimeError(f"the PostgreSQL server did not start:\n{last}")

    def _wait_ready(self, timeout: float = 60) -> bool:
        import psycopg

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                return False
            try:
                with psycopg.connect(**self._superuser(), connect_timeout=2):
                    return True
            except psycopg.OperationalError:
                time.sleep(0.1)
        return False

    def _client_files(self) -> None:
        """A .pgpass with the application role's password, as a station keeps it (mode 0600)."""
        self.pgpass.parent.mkdir(mode=0o700)
        self.pgpass.write_text(f"*:{self.port}:*:{APP_ROLE}:{self.app_password}\n")
        os.chmod(self.pgpass, 0o600)

    def _superuser(self, dbname: str = "postgres") -> dict:
        return {"host": str(self.socket_dir), "port": self.port, "user": "postgres", "dbname": dbname,
                "password": self.superuser_password}

    # --- what the tests ask of it ------------------------------------------------------------------------
    def admin(self, statement: str, *, ids=(), literals=(), dbname: str = "postgres") -> None:
        """Run a statement as the superuser. DDL takes no parameters, so names and literals are quoted
        by psycopg.sql: ``{i0}``, ``{i1}``... are ``ids``, ``{l0}``... are ``literals``."""
        import psycopg
        from psycopg import sql

        parts = {f"i{k}": sql.Identifier(v) for k, v in enumerate(ids)}
        parts |= {f"l{k}": sql.Literal(v) for k, v in enumerate(literals)}
        with psycopg.connect(**self._superuser(dbname), autocommit=True) as conn:
            conn.execute(sql.SQL(statement).format(**parts))

    def superuser_sql(self, query: str, params=(), dbname: str = "postgres") -> list[tuple]:
        import psycopg

        with psycopg.connect(**self._superuser(dbname), autocommit=True) as conn:
            cur = conn.execute(query, params)
            return cur.fetchall() if cur.description else []

    def database(self, name: str, *, schema: bool = True) -> str:
        """A new database the application role may connect to; with ``schema``, an empty schema
        ``harvest`` owned by that role (what an administrator hands a site), else none. Returns its
        URL over the Unix socket, with no password in it."""
        self.admin("CREATE DATABASE {i0}", ids=[name])
        self.admin("REVOKE ALL ON DATABASE {i0} FROM PUBLIC", ids=[name])
        self.admin("GRANT CONNECT, TEMP ON DATABASE {i0} TO {i1}", ids=[name, APP_ROLE])
        if schema:
            self.admin("CREATE SCHEMA harvest AUTHORIZATION {i0}", ids=[APP_ROLE], dbname=name)
        return self.url(name)

    def url(self, dbname: str, **query: str) -> str:
        extra = "".join(f"&{k}={v}" for k, v in query.items())
        return f"postgresql://{APP_ROLE}@/{dbname}?host={self.socket_dir}&port={self.port}{extra}"

    def tcp_url(self, dbname: str) -> str:
        return f"postgresql://{APP_ROLE}@127.0.0.1:{self.port}/{dbname}"

    # --- the end -------------------------------------------------------------------------------------------
    def stop(self, *, remove: bool = True, wait_s: int = 30) -> None:
        """pg_ctl stop -m fast; if the server is still there, SIGKILL to its process group and to each
        of its children's (a postmaster child leads a session of its own, so the postmaster can signal
        it and what it runs). Then nothing of it may be running, and its folder goes."""
        proc, self.proc = self.proc, None
        if proc is not None:
            family = processes_of(proc.pid)
            if proc.poll() is None:
                with contextlib.suppress(subprocess.TimeoutExpired, OSError):
                    self._run(str(self.bin / "pg_ctl"), "stop", "-D", str(self.data), "-m", "fast", "-w", "-t",
                              str(wait_s), timeout=wait_s + 10)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=min(10, wait_s))
            family |= processes_of(proc.pid)
            for pid in sorted(family):  # the fallback: whatever is left of it
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(pid, signal.SIGKILL)
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            proc.wait()
            deadline = time.monotonic() + 10
            while (left := [p for p in family if running(p)]) and time.monotonic() < deadline:
                time.sleep(0.05)
            if left:
                raise RuntimeError(f"processes of the test server are still running: {left}")
        if remove:
            shutil.rmtree(self.base, ignore_errors=True)


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie, waiting for a parent to reap it, runs nothing)."""
    fields = _stat(pid)
    return fields is not None and fields[0] not in ("Z", "X")


def processes_of(pid: int) -> set[int]:
    """``pid`` and its descendants, found by their parent in /proc."""
    parent: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (fields := _stat(int(entry.name))) is not None:
            parent[int(entry.name)] = int(fields[1])
    out, todo = {pid}, [pid]
    while todo:
        p = todo.pop()
        for child, ppid in parent.items():
            if ppid == p and child not in out:
                out.add(child)
                todo.append(child)
    return out


# --- one mission on either backend of the store (the `backend` fixture of tests/conftest.py) ----------------
class FolderBackend:
    """The store a test made, as it is: a mission folder."""

    name = "folder"

    def __call__(self, store):
        return store

    def reopen(self, store):
        """The same mission opened anew (another process's store: its own cache, its own lock)."""
        from harvest.store import MissionStore

        return MissionStore.open(store.root)

    def opener(self, store) -> str:
        """Python that opens the mission as ``store`` in another process."""
        return f"__import__('harvest.store', fromlist=['MissionStore']).MissionStore.open({str(store.root)!r})"

    def close(self) -> None:
        pass


class CatalogueBackend:
    """The same mission in the catalogue: the folder a test made, pushed by ``harvest sync`` into a fresh
    database, then opened through ``harvest.workspace.open_mission(url, name)``."""

    name = "catalogue"

    def __init__(self, url: str, files: Path):
        self.url, self.files = url, files
        self.opened: list = []

    def __call__(self, store):
        from harvest.store.pg import sync_mission
        from harvest.workspace import open_mission

        report = sync_mission(store, self.url, files=self.files)
        assert not report.problems and not report.conflicts, report.line()
        return self._kept(open_mission(self.url, store.view().name))

    def reopen(self, store):
        from harvest.store.pg import open_catalogue_mission

        return self._kept(open_catalogue_mission(self.url, store.name))

    def opener(self, store) -> str:
        return f"__import__('harvest.store.pg', fromlist=['x']).open_catalogue_mission({self.url!r}, {store.name!r})"

    def _kept(self, mission):
        self.opened.append(mission)
        return mission

    def close(self) -> None:
        for mission in self.opened:
            mission.close()
