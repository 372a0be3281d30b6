"""``harvest app`` and ``harvest users``: serving the review to a team, safely.

The app is refused beyond loopback while the workspace has no accounts (anyone on the network would see
and change every mission), and its TLS files are checked before anything listens, so a refused start
leaves no server behind.
"""

from __future__ import annotations

import getpass
import ipaddress
import json
import math
import os
import socket
import ssl
import sys
from pathlib import Path

from harvest.cli.common import EXIT_BAD_INPUT, EXIT_OK, workspace_of, ws_hint


class ServeError(ValueError):
    """The app cannot be served as asked; the message says why and what to do."""


def is_loopback(address: str, port: int) -> bool:
    """Whether every address ``address`` resolves to is loopback (127.0.0.0/8, ::1): a host name
    counts by what it resolves to, so ``localhost`` is loopback and ``0.0.0.0`` is not."""
    try:
        infos = socket.getaddrinfo(address, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ServeError(f"--address {address}: cannot be resolved ({exc.strerror})") from None
    ips = {ipaddress.ip_address(info[4][0].split("%")[0]) for info in infos}
    return bool(ips) and all(ip.is_loopback for ip in ips)


def check_tls(cert: str | None, key: str | None) -> None:
    """Both files or neither; each readable; the key the certificate's own (ssl loads the pair)."""
    if bool(cert) != bool(key):
        raise ServeError("--tls-cert and --tls-key go together: give both, or neither")
    if not cert:
        return
    for flag, path in (("--tls-cert", cert), ("--tls-key", key)):
        if not Path(path).is_file():
            raise ServeError(f"{flag} {path}: no such file")
    try:
        ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(cert, key)
    except ssl.SSLError as exc:
        raise ServeError(f"{cert} / {key}: not a certificate and its private key ({exc.reason or exc}); "
                         "the key must be the certificate's own, both in PEM") from None
    except OSError as exc:
        raise ServeError(f"{cert} / {key}: cannot be read ({exc.strerror or exc})") from None


def cmd_app(args) -> int:
    from harvest.accounts import AccountsError
    from harvest.login import trusted_proxies
    from harvest.resources import bundled, in_source_tree
    from harvest.store import StoreError
    from harvest.workspace import describe_workspace

    app = bundled("app", "main.py")
    if not app.is_file():
        print(f"error: {app}: the app is not installed beside harvest", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        workspace = workspace_of(args)
        workspace = workspace.resolve() if isinstance(workspace, Path) else workspace
        accounts = _open_accounts(args, workspace)
        accounts_file = accounts.where
        loopback = is_loopback(args.address, args.port)
        if not loopback and not accounts:
            raise ServeError(f"--address {args.address} is not loopback, and {accounts_file} has no accounts: "
                             "anyone on the network could see and change every mission. Add one first: "
                             f"harvest users add NAME --role admin{ws_hint(args)}")
        check_tls(args.tls_cert, args.tls_key)
        proxies = trusted_proxies(",".join(args.trusted_proxy))
        if proxies and not accounts:  # behind a proxy every client looks local: that is no single operator
            raise ServeError(f"--trusted-proxy serves clients of another machine, and {accounts_file} has no "
                             f"accounts; add one first: harvest users add NAME --role admin{ws_hint(args)}")
        if not (math.isfinite(args.session_hours) and args.session_hours > 0) or not (
                math.isfinite(args.login_wait) and args.login_wait >= 0):
            raise ServeError("--session-hours must be a number above 0 and --login-wait a number of seconds")
    except (AccountsError, ServeError, StoreError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not loopback and not args.tls_cert:
        print(f"warning: serving on {args.address} without TLS: passwords and frames travel in clear; "
              "use --tls-cert/--tls-key, or a reverse proxy with TLS (README 'Serving a team')", file=sys.stderr)
    # the workspace reaches the server in its environment, never its command line (a catalogue's URL given on
    # the command line holds no password: workspace_of refused one); the catalogue keeps its own accounts
    env = {k: v for k, v in os.environ.items() if k != "HARVEST_ACCOUNTS"}
    env |= {"HARVEST_WORKSPACE": str(workspace), "HARVEST_SESSION_HOURS": str(args.session_hours),
            "HARVEST_LOGIN_WAIT": str(args.login_wait), "HARVEST_TRUSTED_PROXIES": ",".join(sorted(proxies)),
            "HARVEST_PORT": str(args.port), "HARVEST_TLS": "1" if args.tls_cert else "",
            # the server (uvicorn) takes a client's address from X-Forwarded-For only from these proxies; its
            # default trusts any local process, which could then pose as any address
            "FORWARDED_ALLOW_IPS": ",".join(sorted(proxies))}
    if accounts.path is not None:
        env["HARVEST_ACCOUNTS"] = str(accounts.path)
    else:  # exports and evaluations of a catalogue's missions: here, as the CLI's (the app runs from its clone)
        env["HARVEST_OUTPUT"] = str(Path(os.environ.get("HARVEST_OUTPUT") or ".").resolve())
    if args.classes:
        env["HARVEST_CLASSES"] = str(Path(args.classes).resolve())
    cmd = [
        # app/server.py warms the pages' caches in the server's process, then runs Streamlit's own CLI
        sys.executable, str(app.parent / "server.py"), "run", str(app),
        "--server.address", args.address, "--server.port", str(args.port), "--server.headless", "true",
        "--browser.gatherUsageStats", "false", "--client.showErrorDetails", "none",
        "--client.toolbarMode", "minimal", "--server.fileWatcherType", "none", "--global.developmentMode", "false",
        # Streamlit's full gc.collect() after every script run walks every object the server holds: with a
        # 100,000-frame mission's parsed log that was about 0.2-0.3 s on each key press and page open
        # (py-spy, bench/review_pace.py's mission); Python's own generational collector still runs
        "--runner.postScriptGC", "false",
        # no page uses magic (a bare expression written to the page): without it a page's first run skips an AST pass
        "--runner.magicEnabled", "false",
    ]
    if args.tls_cert:
        cmd += ["--server.sslCertFile", str(Path(args.tls_cert).resolve()),
                "--server.sslKeyFile", str(Path(args.tls_key).resolve())]
    scheme = "https" if args.tls_cert else "http"
    who = f"{len(accounts.accounts())} accounts, login required" if accounts else "no accounts: one operator, loopback"
    print(f"harvest app on {scheme}://{args.address}:{args.port}  (workspace {describe_workspace(workspace)}; {who}; "
          "Ctrl-C stops)", flush=True)
    # exec, not a child: this process becomes the server, so SIGTERM or Ctrl-C reach Streamlit itself
    # and nothing is left listening when `harvest app` is stopped
    os.chdir(app.parent.parent if in_source_tree() else app.parent)  # the clone's .streamlit/config.toml
    os.execve(sys.executable, cmd, env)
    return EXIT_OK  # not reached


def cmd_users(args) -> int:
    from harvest.accounts import AccountsError, check_name
    from harvest.store import StoreError

    path = "the accounts"
    try:
        accounts = _open_accounts(args, workspace_of(args))
        path = accounts.where
        if args.users_command == "list":
            rows = [{"name": a.name, "role": a.role, "created": a.created} for a in accounts.accounts()]
            if args.json:
                print(json.dumps(rows, indent=2))
            elif not rows:
                print(f"no accounts in {path}: the app serves one operator on loopback; "
                      f"harvest users add NAME --role admin{ws_hint(args)} adds the first")
            for r in rows if not args.json else []:
                print(f"{r['name']:<20}{r['role']:<10}{r['created']}")
            return EXIT_OK
        if args.users_command == "add":
            check_name(args.name)  # before asking for a password
            if accounts.user(args.name) is not None:
                raise AccountsError(f"{path}: account {args.name!r} exists already (harvest users passwd changes "
                                    "its password)")
            if not accounts and args.role != "admin":
                raise AccountsError("the first account must be an admin (--role admin): someone has to manage the others")
            warnings = accounts.add(args.name, args.role, _password(f"password for {args.name}: "))
            done = f"added {args.name} ({args.role}) to {path}"
        elif args.users_command == "passwd":
            if accounts.user(args.name) is None:  # before asking for a password
                raise AccountsError(f"{path}: no account {args.name!r} (harvest users list shows them)")
            warnings = accounts.set_password(args.name, _password(f"new password for {args.name}: "))
            done = f"password of {args.name} changed"
        elif args.users_command == "role":
            warnings = accounts.set_role(args.name, args.new_role)
            done = f"{args.name} is now a {args.new_role}"
        else:
            warnings = accounts.remove(args.name)
            done = f"removed {args.name}"
    except (AccountsError, StoreError, _PasswordError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # the folder cannot be written (read-only, full)
        print(f"error: {exc.filename or path}: cannot write the accounts ({exc.strerror or exc}); nothing was "
              "changed", file=sys.stderr)
        return EXIT_BAD_INPUT
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(done)
    return EXIT_OK


class _PasswordError(ValueError):
    pass


def _password(prompt: str) -> str:
    """Twice on a terminal; one line from standard input otherwise (scripts, tests). Never echoed or logged."""
    if sys.stdin.isatty():
        first = getpass.getpass(prompt)
        if getpass.getpass("again: ") != first:
            raise _PasswordError("the two passwords differ; nothing was changed")
        return first
    line = sys.stdin.readline()
    return line[:-1] if line.endswith("\n") else line


def _open_accounts(args, workspace):
    """The accounts of the command's workspace (harvest.workspace.open_accounts): a folder's file resolved
    now (the app runs from another folder), or the catalogue's."""
    from harvest.accounts import accounts_path
    from harvest.workspace import open_accounts

    named = getattr(args, "accounts", None)
    if isinstance(workspace, Path):
        return open_accounts(workspace, (Path(named) if named else accounts_path(workspace.resolve())).resolve())
    return open_accounts(workspace, named)
