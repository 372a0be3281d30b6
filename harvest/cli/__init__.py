"""The ``harvest`` command: ``main`` parses the arguments and calls the library (harvest.cli.main);
every option and its help live in harvest.cli.parser; the on-board commands in harvest.cli.record."""

from harvest.cli.main import main

__all__ = ["main"]
