"""User-facing errors.

A :class:`UserError` is a mistake in what the user gave us (a config key, an image, a path). The CLI prints
its message as one line and exits with status 2, without a traceback. Library code raises it (or a plain
``ValueError`` for programming errors on Python arguments) before any computation starts.

A config's problems are collected first and raised together as one :class:`ConfigErrors`; each
:class:`Problem` reads ``<dotted.key>: <what was wrong>; expected <what>[; try <TOML>]``, and the error puts
the file in front of each line::

    configs/x.toml: texture.varient: unknown key; expected one of size, variant, supersample; try variant = "glm"

The text of every error is terminal-safe (``safe_text.terminal_text``): a path or key holding a newline,
``ESC`` or another control character shows it as an escape (``\\n``, ``\\x1b``), so an error stays on its
line and sends nothing to the terminal but text.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from asphaltfit._src.core.safe_text import terminal_text

__all__ = ["ConfigErrors", "Problem", "UserError"]


class UserError(Exception):
    """A problem with user input, reported as one line: ``where: what``, each escaped for a terminal
    (``where`` and ``what`` are kept so)."""

    def __init__(self, where: str, what: str):
        self.where = terminal_text(where)
        self.what = terminal_text(what)
        super().__init__(f"{self.where}: {self.what}" if self.where else self.what)


@dataclasses.dataclass(frozen=True)
class Problem:
    """One problem in a config.

    Attributes:
      key: the dotted key, e.g. ``"texture.size"``, ``"octaves[2].frequency"``,
        ``"fit.targets[0].weights.quantiles"``.
      what: what was wrong, e.g. ``'got "big"'``, ``"unknown key"``, ``"missing"``.
      expected: what was expected, e.g. ``"an integer in [4, 65536]"``.
      hint: a line of valid TOML to put in the key's table instead (``'variant = "glm"'``), or ``""``.
    """

    key: str
    what: str
    expected: str
    hint: str = ""

    def __str__(self) -> str:
        text = f"{self.key}: {self.what}; expected {self.expected}"
        return terminal_text(f"{text}; try {self.hint}" if self.hint else text)


class ConfigErrors(UserError):
    """Every problem found in one config, reported together.

    Attributes:
      where: the config file.
      details: the :class:`Problem` s, in document order.
      problems: the same as text, ``"<dotted.key>: ..."`` (without the file), one per problem.
      lines: ``"<file>: <dotted.key>: ..."``, one per problem.
    """

    def __init__(self, path: str, problems: Sequence[Problem]):
        if not problems:
            raise ValueError("ConfigErrors needs at least one problem")
        self.details = tuple(problems)
        self.problems = [str(p) for p in self.details]
        self.lines = [f"{terminal_text(path)}: {p}" for p in self.problems]
        super().__init__(path, self.problems[0] if len(self.problems) == 1 else f"{len(self.problems)} problems")
        if len(self.problems) > 1:  # one line per problem, each escaped
            self.what = f"{len(self.problems)} problems:\n" + "\n".join(self.lines)
            self.args = (f"{self.where}: {self.what}",)
