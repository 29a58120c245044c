"""User text (a config's path or name) made safe to embed in the files we generate, and in the lines we
print.

A newline in a config path or name, written as is into a ``//`` comment of the GLSL, a ``#`` comment of
``asphaltfit.toml`` or the docstring of the Blender script, ends the comment and turns the rest of the
line into code: the GLSL stops compiling and the TOML stops parsing. These functions escape such text
the way Python's ``repr`` does (``\\n``, ``\\x1b``, ``\\u2028``), so it stays readable and stays on its
line. Config values that are *names* (``name``, octave names) are refused with control characters
instead (``config/document.py``); paths cannot be refused, so they are escaped.

The same holds for a terminal: a file name with a newline breaks the one-line rule of an error, and one
with ``ESC`` or ``BEL`` sends escape sequences to the terminal (a title change, a colour, a cleared
screen). ``terminal_text`` escapes those and the invisible format characters (category ``Cf``: the
bidirectional overrides that reorder what a line seems to say); every error, warning and note that shows
a path, a key or other user text passes it through (``errors.py``, ``cli/main.py``).

Line breaks are every character that ``str.splitlines`` breaks at, and other control characters
(Unicode category ``Cc``, tab included).
"""

from __future__ import annotations

import unicodedata

__all__ = ["comment_text", "docstring_text", "has_control", "terminal_text"]


def has_control(text: str) -> bool:
    """Whether ``text`` holds a line break or another control character."""
    return any(_is_control(ch) for ch in text)


def _is_control(ch: str) -> bool:
    return unicodedata.category(ch) in ("Cc", "Zl", "Zp")


def _escape(ch: str) -> str:
    code = ord(ch)
    return {"\n": "\\n", "\r": "\\r", "\t": "\\t"}.get(ch) or (
        f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"
    )


def comment_text(text: str, *, ascii_only: bool = False) -> str:
    """``text`` on one line, for a line comment: control characters as escapes.

    Args:
      text: any string.
      ascii_only: also escape every non-ASCII character and the backslash (GLSL before 4.20 allows
        only ASCII, and a backslash at the end of a ``//`` comment continues it on the next line).

    Example:
      >>> comment_text("a\\nb.toml")
      'a\\\\nb.toml'
    """
    out = []
    for ch in str(text):
        if ascii_only and ch == "\\":
            out.append("\\\\")
        elif _is_control(ch) or (ascii_only and ord(ch) > 0x7E):
            out.append(_escape(ch))
        else:
            out.append(ch)
    return "".join(out)


def terminal_text(text) -> str:
    """``str(text)`` safe to print on a terminal, on one line: control characters, line breaks and
    format characters (``Cf``) as escapes (``\\n``, ``\\x1b``, ``\\x07``, ``\\u202e``).

    Example:
      >>> terminal_text("no\\nsuch\\x1b]0;pwned\\x07.png")
      'no\\\\nsuch\\\\x1b]0;pwned\\\\x07.png'
    """
    text = str(text)
    if text.isprintable():  # the common case: nothing to escape (isprintable is false for Cc, Zl, Zp, Cf)
        return text
    return "".join(_escape(ch) if _is_control(ch) or unicodedata.category(ch) == "Cf" else ch for ch in text)


def docstring_text(text: str) -> str:
    """``text`` for the inside of a generated Python ``\"\"\"`` docstring (not a raw one): one line, with
    backslashes and double quotes escaped, so it neither ends the docstring nor starts an escape."""
    return comment_text(str(text).replace("\\", "\\\\").replace('"', '\\"'))
