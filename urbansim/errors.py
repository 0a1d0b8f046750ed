"""Errors that mean "the input is wrong", as opposed to bugs.

Every user-facing entry point (the command line, config loaders, asset loaders) raises
`ConfigError` for bad input. The command line turns it into one line on stderr and exit
code 2; library callers can catch it and read `field` to know what to fix.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A user-supplied value is out of range, malformed or inconsistent.

    `field` names the offending input (a config key, CLI flag or file path) so the
    message can say what to change and to what.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.detail = message
        super().__init__(one_line(f"{field}: {message}"))


def one_line(text: str) -> str:
    """`text` with every unprintable character (a newline in a file's key, a terminal escape)
    written as its escape sequence: a message stays one line, whatever the input held."""
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)
