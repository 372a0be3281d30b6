"""Who may do what on a ground station: accounts, roles, and the one check every change goes through.

A team reviews one workspace from its own browsers, so the workspace holds the accounts
(``accounts.json``, mode 0600, beside ``missions/``; ``$HARVEST_ACCOUNTS`` or ``--accounts`` put it
elsewhere, for a workspace on a card that keeps no file modes). Passwords are stored only as Argon2id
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


class Accounts:
    """The accounts file of one workspace. Every change rewrites it atomically at mode 0600."""

    def __init__(self, path: Path, users: dict[str, dict], cookie_key: str):
        self.path = path
        self._users = users
        self.cookie_key = cookie_key

    # --- reading --------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path) -> Accounts:
        """The accounts at ``path``; an empty set when the file does not exist. A file that exists but
        cannot be read or is not an accounts file is an AccountsError naming it: never "no accounts",
        which would open the app to anyone."""
        path = Path(path)
        try:
            if not path.exists():
                return cls(path, {}, "")
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise AccountsError(f"{path}: the accounts file cannot be read ({type(exc).__name__}: {exc}); "
                                "fix or remove it (removing it removes every account)") from None
        users = data.get("users") if isinstance(data, dict) else None
        if (not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(users, dict)
                or not isinstance(data.get("cookie_key"), str)):
            raise AccountsError(f"{path}: not a harvest accounts file (expected format {FORMAT!r} with users "
                                "and cookie_key)")
        for name, row in users.items():
            if (not isinstance(row, dict) or row.get("role") not in ROLES
                    or not str(row.get("hash", "")).startswith("$argon2")):
                raise AccountsError(f"{path}: account {name!r} is malformed (needs a role of {', '.join(ROLES)} "
                                    "and an argon2 hash)")
        return cls(path, users, data["cookie_key"])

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

    # --- changing -------------------------------------------------------------------------------------
    def add(self, name: str, role: str, password: str) -> list[str]:
        """Add an account; returns warnings (a file system that keeps no modes)."""
        name = check_name(name)
        if name in self._users:
            raise AccountsError(f"{self.path}: account {name!r} exists already (harvest users passwd changes its "
                                "password)")
        return self._save({**self._users, name: {"role": check_role(role), "hash": _hash(password),
                                                 "created": utc_iso()}})

    def set_password(self, name: str, password: str) -> list[str]:
        row = self._existing(name)
        return self._save({**self._users, name: {**row, "hash": _hash(password)}})

    def set_role(self, name: str, role: str) -> list[str]:
        role = check_role(role)
        row = self._existing(name)
        if row["role"] == "admin" and role != "admin" and self._admins() == [name]:
            raise AccountsError(f"{name} is the last admin: make another admin first")
        return self._save({**self._users, name: {**row, "role": role}})

    def remove(self, name: str) -> list[str]:
        row = self._existing(name)
        if row["role"] == "admin" and self._admins() == [name]:
            raise AccountsError(f"{name} is the last admin: make another admin first (removing every account: "
                                f"delete {self.path})")
        return self._save({n: r for n, r in self._users.items() if n != name})

    def _existing(self, name: str) -> dict:
        if name not in self._users:
            raise AccountsError(f"{self.path}: no account {name!r} (harvest users list shows them)")
        return self._users[name]

    def _admins(self) -> list[str]:
        return [n for n, r in self._users.items() if r["role"] == "admin"]

    def _save(self, users: dict[str, dict]) -> list[str]:
        """Write ``users`` (then keep them): a refused change leaves the file and this object as they were."""
        if users and not any(r["role"] == "admin" for r in users.values()):
            raise AccountsError("the first account must be an admin (--role admin): someone has to manage the others")
        key = self.cookie_key or secrets.token_urlsafe(32)
        text = json.dumps({"format": FORMAT, "version": 1, "cookie_key": key, "users": users}, indent=2) + "\n"
        atomic_write_text(self.path, text, mode=0o600)
        self._users, self.cookie_key = users, key
        return mode_warnings(self.path)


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


def acting_user(workspace: str | Path, name: str | None) -> User:
    """Who a script or notebook acts as. It has the files already, so this is attribution, not
    protection: without accounts, ``name`` (else ``local``) as an admin; with accounts, ``name`` must be
    one, and its role applies."""
    accounts = Accounts.load(accounts_path(workspace))
    if not accounts:
        return User(check_name(name), "admin") if name else LOCAL
    if not name:
        raise AccountsError(f"{accounts.path}: this workspace has accounts; say who you are (user='NAME')")
    user = accounts.user(name)
    if user is None:
        raise AccountsError(f"{accounts.path}: no account {name!r} (harvest users list shows them)")
    return user
