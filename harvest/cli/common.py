"""What every ``harvest`` subcommand shares: exit codes, the taxonomy, the workspace hint."""

from __future__ import annotations

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM; what was done is kept


def taxonomy_of(args):
    from harvest.classes import load_taxonomy

    return load_taxonomy(args.classes)


def ws_hint(args) -> str:
    return f" --workspace {args.workspace}" if getattr(args, "workspace", None) else ""


def workspace_of(args):
    """The command's workspace: a folder (a Path), or a catalogue's URL (text), refused with a password in
    it when it came on the command line (ps shows arguments; $HARVEST_WORKSPACE is the process's own)."""
    from harvest.store.pg.url import is_catalogue_url, refuse_password_in_argv
    from harvest.workspace import workspace_location

    given = getattr(args, "workspace", None)
    if is_catalogue_url(given):
        refuse_password_in_argv(given, "--workspace")
    return workspace_location(given)
