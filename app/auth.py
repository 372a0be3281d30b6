"""Who is using this page: the login form, the session and its cookie, the logout.

The rules are harvest's (harvest.accounts: accounts, roles; harvest.login: the throttle, the client's
address, the log); the signed login cookie is streamlit-authenticator's (a JWT signed with the
workspace's secret, PyJWT underneath). Until someone has logged in, this module renders the login form
and stops the script, so nothing of the workspace reaches that browser: no mission name, frame id or
image. A session ends after ``HARVEST_SESSION_HOURS`` without activity, and the cookie, renewed while
the user works, runs out with it. On a catalogue the cookie is the catalogue's (every app server on it
reads it, so a proxy's failover keeps the login) and so is the last logout (every server refuses a
cookie issued before it); on a folder both are the server's.
"""

from __future__ import annotations

import contextlib
import os
import time

import streamlit as st

from harvest import clock
from harvest.accounts import LOCAL, Accounts, AccountsError, User
from harvest.login import WAIT_S, LoginThrottle, client_address, trusted_proxies
from harvest.store import StoreError
from harvest.workspace import login_throttle, open_accounts


def _cookie_name(accounts: Accounts) -> str:
    """The login cookie's name. A catalogue's accounts: one name for every app server on it (after its
    cookie secret, which signs the cookie: exactly the servers that can check a cookie share its name),
    so a browser a proxy moves to another server keeps its login. A folder's: one name per server and
    accounts file, since cookies are not kept apart by port and two unrelated apps on one host (or one
    host's http and https) must not read each other's."""
    import hashlib

    from harvest.workspace import describe_workspace

    if _shared(accounts):
        where = f"catalogue:{accounts.cookie_key}"
    else:
        where = (f"{os.environ.get('HARVEST_ACCOUNTS') or describe_workspace(os.environ.get('HARVEST_WORKSPACE'))}"
                 f":{os.environ.get('HARVEST_PORT', '')}")
    return "harvest_login_" + hashlib.sha256(where.encode()).hexdigest()[:10]


def _shared(accounts: Accounts) -> bool:
    """Whether these accounts are a catalogue's, which every app server on it reads."""
    from harvest.store.pg.accounts import CatalogueAccounts

    return isinstance(accounts.storage, CatalogueAccounts)


def _session_s() -> float:
    return float(os.environ.get("HARVEST_SESSION_HOURS") or 12) * 3600


_LOADED: dict = {}


def _load_accounts() -> Accounts:
    """The workspace's accounts (harvest.workspace.open_accounts: its file, or a catalogue's tables), read
    again only when they changed (every run and every action asks: a key press should not cost a file
    read and a JSON parse, or a catalogue's rows, each time; Accounts.fresh is one stat or one query).
    AccountsError when they cannot be read."""
    where = (os.environ.get("HARVEST_WORKSPACE"), os.environ.get("HARVEST_ACCOUNTS"))
    cached = _LOADED.get(where)
    accounts = cached.fresh() if cached is not None else open_accounts(where[0])
    if accounts is not cached:
        _LOADED.clear()
        _LOADED[where] = accounts
    return accounts


def current_user() -> User:
    """Who acts now, checked again from the accounts file and the session's age: a widget's callback
    runs before the page script (and so before :func:`signed_in_user`), so an action must not trust
    the user the last run saw. AccessDenied when there is no valid session."""
    from harvest.accounts import AccessDenied

    try:
        accounts = _load_accounts()
    except AccountsError:
        raise AccessDenied("the accounts file cannot be read; nothing was changed") from None
    if not accounts:
        return LOCAL
    ss = st.session_state
    name = ss.get("harvest_user")
    user = accounts.user(name) if name else None
    fresh = clock.now() - ss.get("harvest_seen", 0) <= _session_s()
    if user is None or not fresh or accounts.session_key(name) != ss.get("harvest_key"):
        raise AccessDenied("your session has ended; log in again (nothing was changed)")
    return user


@st.cache_resource
def _throttle(workspace: str | None, wait_s: float) -> LoginThrottle:
    """In memory for a folder; in a catalogue, shared by its every app server and kept over a restart
    (on harvest.clock, which a test moves on instead of sleeping through the wait)."""
    return login_throttle(workspace, wait_s=wait_s)


@st.cache_resource
def _logged_out() -> dict[str, float]:
    """User -> when they last logged out on this server: a cookie issued before that is refused, even when
    the browser had no time to delete it (the deletion covers a restart; a catalogue's servers also keep
    it in the catalogue: :func:`_last_logout`)."""
    return {}


def _note_logout(accounts: Accounts, name: str) -> None:
    """The logout, against the cookie's iat (both on the system's clock): in this server's memory, and for
    a catalogue in the catalogue, so every server on it refuses a cookie issued before it."""
    at = time.time()
    _logged_out()[name] = at
    if _shared(accounts):
        try:
            accounts.storage.log_out(name, at)
        except StoreError as exc:  # this server refuses the cookie all the same, and the browser deletes it
            print(f"harvest app: error: the logout of {name} is not kept in the catalogue: {exc}", flush=True)


def _last_logout(accounts: Accounts, name: str) -> float:
    """When ``name`` last logged out: on this server, or on any server of the catalogue. A catalogue
    that cannot say means no cookie login (the password still works): never a cookie let through unchecked."""
    here = _logged_out().get(name, 0.0)
    if not _shared(accounts):
        return here
    try:
        return max(here, accounts.storage.logged_out(name))
    except StoreError as exc:
        print(f"harvest app: error: {exc}", flush=True)
        return float("inf")


def _cookies(accounts: Accounts):
    from streamlit_authenticator.controllers import CookieController

    return CookieController(_cookie_name(accounts), accounts.cookie_key, _session_s() / 86400)


def signed_in() -> bool:
    """Whether this session has its user already (always, without accounts)."""
    try:
        accounts = _load_accounts()
    except AccountsError:
        return False  # signed_in_user says why
    return not accounts or bool(st.session_state.get("harvest_user"))


def signed_in_user() -> User:
    """The user of this session; renders the login form and stops the script until there is one."""
    try:
        accounts = _load_accounts()
    except AccountsError as exc:  # never "no accounts": that would open the app to anyone
        print(f"harvest app: error: {exc}", flush=True)  # the details for the operator, not the client
        st.error("The app's accounts cannot be read; the server's console says why.")
        st.stop()
    ss = st.session_state
    if not accounts:
        if not _loopback_request():
            st.error("This workspace has no accounts, so the app serves only this machine (loopback). "
                     "Add one with `harvest users add NAME --role admin`.")
            st.stop()
        return LOCAL
    ss.setdefault("logout", None)  # what streamlit-authenticator's cookie check reads
    cookies = _cookies(accounts)
    now = clock.now()
    if ss.pop("harvest_logout_requested", False):
        _note_logout(accounts, ss.get("harvest_user", ""))
        _end("you logged out")
    elif ss.get("harvest_user") and now - ss.get("harvest_seen", now) > _session_s():
        _end("your session ended after a time without activity; log in again")
    if not ss.get("harvest_user") and not ss.get("logout"):
        token = cookies.get_cookie()  # signed by this workspace's secret and not expired, or None
        name = (token or {}).get("username", "")
        if (token and token.get("exp_date", 0) > now  # expired by this server's clock too (harvest.clock)
                and accounts.user(name) and token.get("key") == accounts.session_key(name)
                and token.get("iat", 0) > _last_logout(accounts, name)):
            _begin(name, now, accounts.session_key(name))
    if not ss.get("harvest_user"):
        if ss.get("logout"):  # the deletion stays on the page (same value each run) until the browser ran it
            with contextlib.suppress(KeyError):  # its Python side forgets a cookie it never read
                cookies.cookie_model.cookie_manager.delete(_cookie_name(accounts), key="harvest_cookie_delete")
        _login_form(accounts, now)
    user = accounts.user(ss["harvest_user"])  # the file is the truth: a removed account is logged out
    if user is None or accounts.session_key(user.name) != ss.get("harvest_key"):
        _end("this account was removed or its password changed; log in again")
        st.rerun()
    ss["harvest_seen"] = now
    _keep_cookie(cookies, accounts, user.name, now)
    return user


def _loopback_request() -> bool:
    """A request from this machine itself, to this machine by name: not through a forwarding proxy
    (which would make everyone look local) and not to another host name (DNS rebinding)."""
    if st.context.ip_address is not None:
        return False
    headers = {k.lower(): v for k, v in st.context.headers.items()}
    if any(h in headers for h in ("x-forwarded-for", "forwarded", "x-real-ip")):
        return False
    host = headers.get("host", "").rsplit(":", 1)[0].strip("[]").lower()
    return host in ("localhost", "127.0.0.1", "::1") or host.startswith("127.")


def _keep_cookie(cookies, accounts: Accounts, name: str, now: float) -> None:
    """The login cookie, on the page on every run with the same value (so its setter runs once and is
    never removed before it ran), renewed every few minutes so it runs out a session after the last
    activity. Its token is the one streamlit-authenticator checks: a JWT (PyJWT, HS256) of the user name
    and the expiry, signed with the workspace's secret."""
    import datetime

    import jwt

    ss = st.session_state
    token, exp, renew = ss.get("harvest_cookie", (None, 0.0, 0.0))
    if token is None or now > renew:
        exp = now + _session_s()
        # iat on the system's clock, which PyJWT checks it against; the expiry on the app's (harvest.clock)
        token = jwt.encode({"username": name, "exp_date": exp, "iat": time.time(), "key": accounts.session_key(name)},
                           accounts.cookie_key, algorithm="HS256")
        ss["harvest_cookie"] = (token, exp, now + min(600.0, _session_s() / 4))
    cookies.cookie_model.cookie_manager.set(
        _cookie_name(accounts), token, key="harvest_cookie_set", secure=bool(os.environ.get("HARVEST_TLS")) or None,
        expires_at=datetime.datetime.fromtimestamp(exp, tz=datetime.UTC))  # with its zone: the browser's may differ


def _begin(name: str, now: float, key: str | None) -> None:
    ss = st.session_state
    ss["harvest_user"], ss["username"], ss["logout"], ss["harvest_seen"] = name, name, None, now
    ss["harvest_key"] = key
    ss.pop("harvest_cookie", None)


def _end(message: str | None = None) -> None:
    ss = st.session_state
    name = ss.get("harvest_user")
    if name:
        _release_claims(name)
    for key in ("harvest_user", "username", "harvest_seen", "harvest_cookie", "harvest_key"):
        ss.pop(key, None)
    ss["logout"] = True
    if message:
        ss["login_message"] = message


def _login_form(accounts: Accounts, now: float) -> None:
    ss = st.session_state
    st.title("harvest")
    box = st.empty()
    with box.form("login", clear_on_submit=True):  # the password leaves the page once sent
        st.subheader("Log in")
        if message := ss.pop("login_message", None):
            st.info(message)
        name = st.text_input("Name", key="login_name", autocomplete="username").strip().lower()
        password = st.text_input("Password", type="password", key="login_password", autocomplete="current-password")
        submitted = st.form_submit_button("Log in", type="primary")
    if not submitted or not name:
        st.stop()
    address = client_address(st.context.ip_address, st.context.headers.get("X-Forwarded-For"),
                             trusted_proxies(os.environ.get("HARVEST_TRUSTED_PROXIES")))
    throttle = _throttle(os.environ.get("HARVEST_WORKSPACE"), float(os.environ.get("HARVEST_LOGIN_WAIT") or WAIT_S))
    account = name if accounts.user(name) else "?"  # unknown names share one count: memory stays bounded
    try:
        wait = throttle.begin(account, address)  # counted as a failure until the password is found right
    except StoreError as exc:  # a catalogue's counts out of reach: no login is checked without them
        print(f"harvest app: error: {exc}", flush=True)
        st.error("Logins cannot be checked just now; the server's console says why.")
        st.stop()
    if wait > 0:
        accounts.log_login(name, address, f"throttled ({wait:.0f} s left)")
        st.error(f"Too many failed logins: wait {wait:.0f} s and try again.")
        st.stop()
    user = accounts.verify(name, password)
    if user is None:
        with contextlib.suppress(StoreError):  # begin() counted it already
            throttle.failed(account, address)
        accounts.log_login(name, address, "wrong name or password")
        st.error("Wrong name or password.")
        st.stop()
    with contextlib.suppress(StoreError):  # the try stays counted: the user is in all the same
        throttle.succeeded(account, address)
    box.empty()
    _begin(user.name, now, accounts.session_key(user.name))


def _release_claims(name: str) -> None:
    from stores import mission_names, store

    from harvest.store.claims import release

    for mission in mission_names():
        with contextlib.suppress(Exception):  # a broken mission must not keep anyone logged in
            release(store(mission), name)


def logout_button(user: User) -> None:
    """Who is signed in, and the way out (not shown without accounts)."""
    if user is LOCAL:
        return
    st.sidebar.caption(f"Signed in as **{user.name}** ({user.role})")
    st.sidebar.button("Log out", key="logout_button",
                      on_click=lambda: st.session_state.update(harvest_logout_requested=True))
