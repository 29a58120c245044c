"""User-facing errors.

A :class:`UserError` is a mistake in what the user gave us (a config key, an image, a path). The CLI prints
its message as one line and exits with status 2, without a traceback. Library code raises it (or a plain
``ValueError`` for programming errors on Python arguments) before any computation starts.
"""

from __future__ import annotations


class UserError(Exception):
    """A problem with user input, reported as one line: ``where: what``."""

    def __init__(self, where: str, what: str):
        self.where = str(where)
        self.what = str(what)
        super().__init__(f"{self.where}: {self.what}" if self.where else self.what)


class ConfigErrors(UserError):
    """Several configuration problems found at once (reported together, one per line)."""

    def __init__(self, path: str, problems: list[str]):
        self.problems = list(problems)
        joined = "; ".join(self.problems)
        super().__init__(path, joined)
