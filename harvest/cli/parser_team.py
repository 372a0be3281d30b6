"""The parser of the commands that serve a team: ``harvest app`` (who may reach it, over what) and
``harvest users`` (the accounts). Kept beside harvest.cli.parser, which calls :func:`add_team_parsers`."""

from __future__ import annotations

from harvest.accounts import ROLES
from harvest.login import WAIT_S


def add_team_parsers(sub, workspace_option) -> None:
    app = sub.add_parser(
        "app",
        help="start the review app in the browser (Streamlit; 127.0.0.1 unless told otherwise)",
        description="Start the review app over the workspace (a folder, or a catalogue's postgresql:// URL: its "
        "accounts and login counts are then the catalogue's, shared by every app server of it): missions, the risk-ordered review queue with the "
        "box editor, the crop gallery, the map, export and evaluate. Offline, no usage statistics. With accounts "
        "(harvest users add) it asks everyone to log in and enforces their roles; without them it serves one "
        "operator on loopback only.",
        epilog="Serving a team: harvest users add NAME --role admin, then harvest app --address 0.0.0.0 --tls-cert "
        "cert.pem --tls-key key.pem (README 'Serving a team').",
    )
    app.add_argument("--port", type=int, default=8501, help="port (default: %(default)s)")
    app.add_argument("--address", default="127.0.0.1",
                     help="address or host name to bind (default: %(default)s). Anything that is not loopback "
                     "needs accounts, and should have --tls-cert/--tls-key: without TLS, passwords travel in clear")
    app.add_argument("--tls-cert", metavar="FILE", help="serve https with this certificate (PEM)")
    app.add_argument("--tls-key", metavar="FILE", help="the certificate's private key (PEM)")
    app.add_argument("--session-hours", type=float, default=12.0,
                     help="a login ends after this long without activity, and so does its cookie (default: %(default)s)")
    app.add_argument("--login-wait", type=float, default=WAIT_S,
                     help="seconds a login must wait after 5 failures in a minute, per account and per client "
                     "address (default: %(default)s)")
    app.add_argument("--trusted-proxy", action="append", default=[], metavar="ADDR",
                     help="a reverse proxy whose X-Forwarded-For names the client (repeat for several); from "
                     "anyone else the header is ignored")
    app.add_argument("--accounts", metavar="FILE",
                     help="the accounts file (default: $HARVEST_ACCOUNTS, else WORKSPACE/accounts.json; a catalogue "
                     "workspace keeps its own, and takes none)")
    workspace_option(app)
    app.set_defaults(command_name="app")

    users = sub.add_parser(
        "users", help="manage the accounts of the review app: add, list, remove, passwd, role",
        description="Accounts of the workspace's review app, stored in WORKSPACE/accounts.json (mode 0600; "
        "Argon2id password hashes, never the passwords), or, for a catalogue workspace (--workspace "
        "postgresql://...), in the catalogue, where every app server of it finds them. Roles: viewer (sees everything, changes nothing), "
        "reviewer (also reviews), admin (also exports, trains, evaluates and manages accounts). The first "
        "account must be an admin.",
    )
    usub = users.add_subparsers(dest="users_command", metavar="ACTION", required=True)
    add = usub.add_parser("add", help="add an account (asks for the password twice; reads one line from a pipe)")
    add.add_argument("name", help="1-32 lower-case letters, digits, '.', '_' or '-'")
    add.add_argument("--role", choices=ROLES, required=True, help="what the account may do")
    lst = usub.add_parser("list", help="list the accounts and their roles")
    lst.add_argument("--json", action="store_true", help="machine-readable output")
    rm = usub.add_parser("remove", help="remove an account (never the last admin)")
    rm.add_argument("name")
    pw = usub.add_parser("passwd", help="set an account's password (asks twice; reads one line from a pipe)")
    pw.add_argument("name")
    role = usub.add_parser("role", help="change an account's role (never demoting the last admin)")
    role.add_argument("name")
    role.add_argument("new_role", choices=ROLES, metavar="ROLE", help=f"one of {', '.join(ROLES)}")
    for p in (add, lst, rm, pw, role):
        p.add_argument("--accounts", metavar="FILE",
                       help="the accounts file (default: $HARVEST_ACCOUNTS, else WORKSPACE/accounts.json; a "
                       "catalogue workspace keeps its own, and takes none)")
        workspace_option(p)
    users.set_defaults(command_name="users")
