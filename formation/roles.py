"""Subcommands of the distributed runtime (filled in by the runtime)."""


def add_parsers(sub):
    return None
