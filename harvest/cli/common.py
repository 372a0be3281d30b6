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
