"""Who is using this page: the login form, the session and its cookie, the logout.

The rules are harvest's (harvest.accounts: accounts, roles; harvest.login: the throttle, the client's
address, the log); the signed login cookie is streamlit-authenticator's (a JWT signed with the
workspace's secret, PyJWT underneath). Until someone has logged in, this module renders the login form
and stops the script, so nothing of the workspace reaches that browser: no mission name, frame id or
image. A session ends after ``HARVEST_SESSION_HOURS`` without activity, and the cookie, renewed while
the user works, runs out with it.
"""

from __future__ import annotations

import contextlib
import os
import time

import streamlit as st

from harvest.accounts import LOCAL, Accounts, AccountsError, User, accounts_path
from harvest.login import WAIT_S, LoginThrottle, client_address, log_login, trusted_proxies

COOKIE = "harvest_login"


def _session_s() -> float:
    return float(os.environ.get("HARVEST_SESSION_HOURS") or 12) * 3600


@st.cache_resource
def _throttle(wait_s: float) -> LoginThrottle:
    return LoginThrottle(wait_s=wait_s)


@st.cache_resource
def _logged_out() -> dict[str, float]:
    """User -> when they last logged out: a cookie issued before that is refused, even when the browser
    had no time to delete it (this server's memory; the deletion covers a restart)."""
    return {}


def _cookies(accounts: Accounts):
    from streamlit_authenticator.controllers import CookieController

    return CookieController(COOKIE, accounts.cookie_key, _session_s() / 86400)


def signed_in() -> bool:
    """Whether this session has its user already (always, without accounts)."""
    from harvest.workspace import workspace_dir

    try:
        accounts = Accounts.load(accounts_path(workspace_dir(os.environ.get("HARVEST_WORKSPACE"))))
    except AccountsError:
        return False  # signed_in_user says why
    return not accounts or bool(st.session_state.get("harvest_user"))


def signed_in_user() -> User:
    """The user of this session; renders the login form and stops the script until there is one."""
    from harvest.workspace import workspace_dir

    path = accounts_path(workspace_dir(os.environ.get("HARVEST_WORKSPACE")))
    try:
        accounts = Accounts.load(path)
    except AccountsError as exc:  # never "no accounts": that would open the app to anyone
        st.error(str(exc))
        st.stop()
    ss = st.session_state
    if not accounts:
        if st.context.ip_address is not None:  # `streamlit run` by hand on a public address
            st.error("This workspace has no accounts, so the app serves only this machine (loopback). "
                     "Add one with `harvest users add NAME --role admin`.")
            st.stop()
        return LOCAL
    ss.setdefault("logout", None)  # what streamlit-authenticator's cookie check reads
    cookies = _cookies(accounts)
    now = time.time()
    if ss.pop("harvest_logout_requested", False):
        _logged_out()[ss.get("harvest_user", "")] = now
        _end("you logged out")
    elif ss.get("harvest_user") and now - ss.get("harvest_seen", now) > _session_s():
        _end("your session ended after a time without activity; log in again")
    if not ss.get("harvest_user") and not ss.get("logout"):
        token = cookies.get_cookie()  # signed by this workspace's secret and not expired, or None
        name = (token or {}).get("username", "")
        if token and accounts.user(name) and token.get("iat", 0) > _logged_out().get(name, 0):
            _begin(name, now)
    if not ss.get("harvest_user"):
        if ss.get("logout"):  # the deletion stays on the page (same value each run) until the browser ran it
            with contextlib.suppress(KeyError):  # its Python side forgets a cookie it never read
                cookies.cookie_model.cookie_manager.delete(COOKIE, key="harvest_cookie_delete")
        _login_form(accounts, path, now)
    user = accounts.user(ss["harvest_user"])  # the file is the truth: a removed account is logged out
    if user is None:
        _end("this account was removed")
        st.rerun()
    ss["harvest_seen"] = now
    _keep_cookie(cookies, accounts, user.name, now)
    return user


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
        token = jwt.encode({"username": name, "exp_date": exp, "iat": now}, accounts.cookie_key, algorithm="HS256")
        ss["harvest_cookie"] = (token, exp, now + min(600.0, _session_s() / 4))
    cookies.cookie_model.cookie_manager.set(COOKIE, token, key="harvest_cookie_set",
                                            expires_at=datetime.datetime.fromtimestamp(exp))


def _begin(name: str, now: float) -> None:
    ss = st.session_state
    ss["harvest_user"], ss["username"], ss["logout"], ss["harvest_seen"] = name, name, None, now
    ss.pop("harvest_cookie", None)


def _end(message: str | None = None) -> None:
    ss = st.session_state
    name = ss.get("harvest_user")
    if name:
        _release_claims(name)
    for key in ("harvest_user", "username", "harvest_seen", "harvest_cookie"):
        ss.pop(key, None)
    ss["logout"] = True
    if message:
        ss["login_message"] = message


def _login_form(accounts: Accounts, path, now: float) -> None:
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
    throttle = _throttle(float(os.environ.get("HARVEST_LOGIN_WAIT") or WAIT_S))
    wait = throttle.wait(name, address)
    if wait > 0:
        log_login(path, name, address, f"throttled ({wait:.0f} s left)")
        st.error(f"Too many failed logins: wait {wait:.0f} s and try again.")
        st.stop()
    user = accounts.verify(name, password)
    if user is None:
        throttle.failed(name, address)
        log_login(path, name, address, "wrong name or password")
        st.error("Wrong name or password.")
        st.stop()
    throttle.succeeded(name)
    box.empty()
    _begin(user.name, now)


def _release_claims(name: str) -> None:
    from common import mission_names, store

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
