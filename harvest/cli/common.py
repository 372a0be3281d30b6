"""What every ``harvest`` subcommand shares: exit codes, the taxonomy, the workspace hint."""

from __future__ import annotations

from pathlib import Path

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM; what was done is kept


def taxonomy_of(args):
    from harvest.classes import load_taxonomy

    return load_taxonomy(args.classes)


def models_dir() -> Path:
    from harvest.resources import bundled, in_source_tree

    return bundled("models") if in_source_tree() else Path("models")


def ws_hint(args) -> str:
    return f" --workspace {args.workspace}" if getattr(args, "workspace", None) else ""
