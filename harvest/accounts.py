"""Who may do what on a ground station: accounts, roles, and the one check every change goes through.

A team reviews one workspace from its own browsers, so the workspace holds the accounts
(``accounts.json``, mode 0600, beside ``missions/``; ``$HARVEST_ACCOUNTS`` or ``--accounts`` put it
elsewhere, for a workspace on a card that keeps no file modes). A workspace that is a catalogue (a
``postgresql://`` URL) keeps them in its tables instead (harvest.store.pg.accounts), so every app server
of the catalogue knows every user. Where they are is a storage (:class:`FileStorage` or the
catalogue's); the rules below (:class:`Accounts`) are written once for both, and
``harvest.workspace.open_accounts`` picks the storage. Passwords are stored only as Argon2id
hashes (argon2-cffi, the maintained reference binding), never in clear. The file also holds the secret
that signs the app's login cookie, so it is as private as the passwords.

Roles, each including the ones before it:

* ``viewer``: sees everything, changes nothing;
* ``reviewer``: also reviews (the Review and Gallery pages, the notebook);
* ``admin``: also exports, trains, evaluates and manages accounts.

:func:`authorize` is the check. :func:`harvest.review.apply` calls it before any change, so a role is
enforced where the work is done, whatever page or script asks. Without accounts (one operator on
loopback) the user is :data:`LOCAL`, an admin named ``local``, and everything works as it always did.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from harvest.atomic import atomic_write_text
from harvest.clock import utc_iso

ROLES = ("viewer", "reviewer", "admin")
"""Lowest first: each role may do everything the roles before it may."""

NEEDS = {"view": "viewer", "review": "reviewer", "export": "admin", "train": "admin", "evaluate": "admin",
         "accounts": "admin"}
"""What each kind of work needs at least."""

ACCOUNTS_FILE = "accounts.json"
FORMAT = "harvest-accounts"
_NAME = re.compile(r"^[a-z0-9][a-z0-9._-]{0,31}$")


class AccountsError(RuntimeError):
    """The accounts file cannot be read or the change is refused; the message says which and why."""


class AccessDenied(PermissionError):
    """The user's role does not allow this work; nothing was changed."""


@dataclass(frozen=True)
class User:
    """Who is acting: a name for the audit trail and a role for :func:`authorize`."""

    name: str
    role: str

    def may(self, work: str) -> bool:
        return ROLES.index(self.role) >= ROLES.index(NEEDS[work])


LOCAL = User("local", "admin")
"""The one operator of a workspace without accounts (loopback only): the events say ``local``."""


def event_user(event: dict) -> str:
    """Who made an audit event; events from before accounts existed were the one local operator's."""
    return event.get("user") or LOCAL.name


def reviewed_by(events) -> dict[str, int]:
    """Frames each user accepted as reviewed (an accept later undone does not count), most first."""
    frames: dict[str, set[str]] = {}
    for e in events:
        if e.get("action") == "accept" and not e.get("undone_by"):
            frames.setdefault(event_user(e), set()).update(e.get("frame_ids") or [])
    return dict(sorted(((u, len(f)) for u, f in frames.items()), key=lambda kv: (-kv[1], kv[0])))


def authorize(user: User, work: str) -> None:
    """Raise AccessDenied unless ``user``'s role allows ``work`` (a key of NEEDS)."""
    if work not in NEEDS:
        raise ValueError(f"unknown kind of work {work!r} (one of {', '.join(NEEDS)})")
    if not isinstance(user, User) or user.role not in ROLES:
        raise AccessDenied(f"{work} needs a signed-in user with a role; got {user!r}")
    if not user.may(work):
        raise AccessDenied(f"{user.name} is a {user.role}: {work} needs the {NEEDS[work]} role or above")


def accounts_path(workspace: str | Path) -> Path:
    """Where a workspace's accounts are: ``$HARVEST_ACCOUNTS`` when set, else ``<workspace>/accounts.json``."""
    env = os.environ.get("HARVEST_ACCOUNTS")
    return Path(env) if env else Path(workspace) / ACCOUNTS_FILE


def _hasher():
    from argon2 import PasswordHasher

    return PasswordHasher()  # Argon2id with the library's current recommended parameters


@dataclass(frozen=True)
class Account:
    name: str
    role: str
    created: str


class FileStorage:
    """Accounts in one JSON file (mode 0600), rewritten atomically on every change; its folder gets
    ``logins.log``. The storage interface, which harvest.store.pg.accounts.CatalogueAccounts shares:
    ``where`` (for messages), ``read()``, ``update(edit, new_key)``, ``stamp()``, ``log(...)``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.where = str(self.path)

    def read(self) -> tuple[dict[str, dict], str]:
        """(users, cookie key); none when the file does not exist. A file that exists but cannot be read or
        is not an accounts file is an AccountsError naming it: never "no accounts", which would open the
        app to anyone."""
        path = self.path
        try:
            if not path.exists():
                return {}, ""
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise AccountsError(f"{path}: the accounts file cannot be read ({type(exc).__name__}: {exc}); "
                                "fix or remove it (removing it removes every account)") from None
        users = data.get("users") if isinstance(data, dict) else None
        if (not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(users, dict)
                or not isinstance(data.get("cookie_key"), str)):
            raise AccountsError(f"{path}: not a harvest accounts file (expected format {FORMAT!r} with users "
                                "and cookie_key)")
        return users, data["cookie_key"]

    def update(self, edit, new_key: str) -> tuple[dict[str, dict], str, list[str]]:
        """Write ``edit(users as the file holds them now)``; an edit that raises leaves the file as it was."""
        users, key = self.read()
        users = edit(users)
        key = key or new_key
        text = json.dumps({"format": FORMAT, "version": 1, "cookie_key": key, "users": users}, indent=2) + "\n"
        atomic_write_text(self.path, text, mode=0o600)
        return users, key, mode_warnings(self.path)

    def stamp(self):
        """What changes when the file does (None: there is none; a file that cannot be stat'ed: a value
        never seen again, so it is read, and its error said)."""
        try:
            st_ = self.path.stat()
        except FileNotFoundError:
            return None
        except OSError:
            return object()
        return st_.st_mtime_ns, st_.st_size, st_.st_ino

    def log(self, account: str, address: str | None, outcome: str) -> None:
        from harvest.login import append_login_line

        append_login_line(self.path.parent / "logins.log", account, address, outcome)


class Accounts:
    """The accounts of one workspace and the rules every change obeys, over a storage (:class:`FileStorage`,
    or a catalogue's: harvest.workspace.open_accounts). What it holds is the state it last read or wrote;
    :meth:`fresh` is it again, read anew when the storage changed. A change re-reads the storage first (a
    catalogue: under a lock), so it is checked against what is there, not against what this one last saw."""

    def __init__(self, storage, users: dict[str, dict] | None = None, cookie_key: str = ""):
        self.storage = storage
        if users is None:
            self._stamp = storage.stamp()  # before the read: a change in between is seen by the next fresh()
            users, cookie_key = self._read(storage.read)
        else:
            self._stamp = _UNSEEN
        self._users, self.cookie_key = self._checked(users), cookie_key

    @property
    def path(self) -> Path | None:
        """The accounts file; None for a catalogue's accounts."""
        return getattr(self.storage, "path", None)

    @property
    def where(self) -> str:
        return self.storage.where

    # --- reading --------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path) -> Accounts:
        """The accounts file at ``path`` (see FileStorage.read)."""
        return cls(FileStorage(path))

    def fresh(self) -> Accounts:
        """These accounts when the storage has not changed since they were read, else read anew (one stat
        of the file, or one query of the catalogue: an app asks on every page run)."""
        return self if self._read(self.storage.stamp) == self._stamp else Accounts(self.storage)

    def _read(self, fn):
        from harvest.store.log_file import StoreError

        try:
            return fn()
        except StoreError as exc:  # a catalogue's: unreachable, at another schema version
            raise AccountsError(str(exc)) from None

    def _checked(self, users: dict[str, dict]) -> dict[str, dict]:
        for name, row in users.items():
            if (not isinstance(row, dict) or row.get("role") not in ROLES
                    or not str(row.get("hash", "")).startswith("$argon2")):
                raise AccountsError(f"{self.where}: account {name!r} is malformed (needs a role of "
                                    f"{', '.join(ROLES)} and an argon2 hash)")
        return users

    def __bool__(self) -> bool:
        return bool(self._users)

    def accounts(self) -> list[Account]:
        return [Account(n, r["role"], r.get("created", "")) for n, r in sorted(self._users.items())]

    def user(self, name: str) -> User | None:
        row = self._users.get(name)
        return User(name, row["role"]) if row else None

    def session_key(self, name: str) -> str | None:
        """A value that changes with the account's password (and when it is removed and added again): a
        login cookie or a session carries it, so a new password ends every session of the old one."""
        import hashlib

        row = self._users.get(name)
        return hashlib.sha256(row["hash"].encode()).hexdigest()[:16] if row else None

    def verify(self, name: str, password: str) -> User | None:
        """The user when ``password`` is theirs, else None (an unknown name costs a hash as well, so
        the time taken does not tell which names exist)."""
        from argon2.exceptions import InvalidHashError, VerificationError

        row = self._users.get(name)
        stored = row["hash"] if row else _dummy_hash()
        try:
            _hasher().verify(stored, password)
        except (VerificationError, InvalidHashError):
            return None
        return User(name, row["role"]) if row else None

    def log_login(self, account: str, address: str | None, outcome: str) -> None:
        """A failed or throttled login: on the console, and in the storage's log (logins.log beside a
        file; harvest.login_log in a catalogue). A log that cannot be written never stops a login."""
        from harvest.login import console_line

        console_line(account, address, outcome)
        self.storage.log(account, address, outcome)

    # --- changing -------------------------------------------------------------------------------------
    def add(self, name: str, role: str, password: str) -> list[str]:
        """Add an account; returns warnings (a file system that keeps no modes)."""
        name, role = check_name(name), check_role(role)
        hashed = _hash(password)

        def edit(users):
            if name in users:
                raise AccountsError(f"{self.where}: account {name!r} exists already (harvest users passwd changes "
                                    "its password)")
            return {**users, name: {"role": role, "hash": hashed, "created": utc_iso()}}

        return self._change(edit)

    def set_password(self, name: str, password: str) -> list[str]:
        hashed = _hash(password)
        return self._change(lambda users: {**users, name: {**self._existing(users, name), "hash": hashed}})

    def set_role(self, name: str, role: str) -> list[str]:
        role = check_role(role)

        def edit(users):
            row = self._existing(users, name)
            if row["role"] == "admin" and role != "admin" and _admins(users) == [name]:
                raise AccountsError(f"{name} is the last admin: make another admin first")
            return {**users, name: {**row, "role": role}}

        return self._change(edit)

    def remove(self, name: str) -> list[str]:
        def edit(users):
            row = self._existing(users, name)
            if row["role"] == "admin" and _admins(users) == [name]:
                every = f" (removing every account: delete {self.path})" if self.path else ""
                raise AccountsError(f"{name} is the last admin: make another admin first{every}")
            return {n: r for n, r in users.items() if n != name}

        return self._change(edit)

    def _existing(self, users: dict[str, dict], name: str) -> dict:
        if name not in users:
            raise AccountsError(f"{self.where}: no account {name!r} (harvest users list shows them)")
        return users[name]

    def _change(self, edit) -> list[str]:
        """Apply ``edit`` to the users as the storage holds them now, and keep the result; a refused change
        leaves the storage and this object as they were."""
        def checked(users):
            new = edit(self._checked(users))
            if new and not _admins(new):
                raise AccountsError("the first account must be an admin (--role admin): someone has to manage "
                                    "the others")
            return new

        self._users, self.cookie_key, warnings = self._read(
            lambda: self.storage.update(checked, secrets.token_urlsafe(32)))
        self._stamp = _UNSEEN  # another change may have come in just after this one: the next fresh() reads
        return warnings


_UNSEEN = object()
"""A stamp no storage gives: the next :meth:`Accounts.fresh` reads the storage again."""


def _admins(users: dict[str, dict]) -> list[str]:
    return [n for n, r in users.items() if r["role"] == "admin"]


def mode_warnings(path: Path) -> list[str]:
    """What is wrong with the file's privacy: readable by others, as on exFAT / FAT cards, which keep
    no modes."""
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        return [f"{path}: this file system does not keep mode 0600 (the file is {mode:o}), so others on this "
                "machine may read the password hashes and the cookie secret; keep the accounts on the ground "
                "station's own disk (HARVEST_ACCOUNTS=/path/accounts.json, or --accounts) — README 'Serving a team'"]
    return []


def check_name(name: str) -> str:
    if not _NAME.match(name or ""):
        raise AccountsError(f"account name {name!r} is not allowed: 1-32 lower-case letters, digits, '.', '_' or '-'")
    return name


def check_role(role: str) -> str:
    if role not in ROLES:
        raise AccountsError(f"role {role!r} is not one of {', '.join(ROLES)}")
    return role


def _hash(password: str) -> str:
    if not password:
        raise AccountsError("an empty password is not allowed")
    return _hasher().hash(password)


_DUMMY: list[str] = []


def _dummy_hash() -> str:
    if not _DUMMY:
        _DUMMY.append(_hasher().hash(secrets.token_urlsafe(16)))
    return _DUMMY[0]


def acting_user(workspace: str | Path | Accounts, name: str | None) -> User:
    """Who a script or notebook acts as. It has the files already, so this is attribution, not
    protection: without accounts, ``name`` (else ``local``) as an admin; with accounts, ``name`` must be
    one, and its role applies. ``workspace``: a folder, or the accounts themselves
    (harvest.workspace.open_accounts, which a catalogue's need)."""
    accounts = workspace if isinstance(workspace, Accounts) else Accounts.load(accounts_path(workspace))
    if not accounts:
        return User(check_name(name), "admin") if name else LOCAL
    if not name:
        raise AccountsError(f"{accounts.where}: this workspace has accounts; say who you are (user='NAME')")
    user = accounts.user(name)
    if user is None:
        raise AccountsError(f"{accounts.where}: no account {name!r} (harvest users list shows them)")
    return user
