"""Typed text shown as text: what a person types on the teaching page reaches the page, the
terminal and ``report.md`` as the characters typed, never as markup or terminal control.

``printable`` writes the characters that move the cursor, end a line or reorder what follows
(control characters, U+2028/U+2029, the bidirectional overrides) as visible ``\\u....`` escapes;
``markdown`` and ``html`` then escape what those formats would read as syntax (an image, a link,
a tag, emphasis), so a sentence such as ``![x](http://...)`` is shown and fetches nothing.
"""
from __future__ import annotations

import html as _html
import unicodedata

# The "Trojan source" controls: they reorder the text shown after them without being seen.
BIDI_CONTROLS = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
# Every character that starts an inline construct in CommonMark / GitHub Markdown mid-line (emphasis,
# code, links and images, raw HTML and entities, strikethrough, math, table cells) and the escape itself.
MARKDOWN_SPECIAL = frozenset("\\`*_[]<>&~$|")


def printable(text: str) -> str:
    """``text`` with control characters, line and paragraph separators and bidirectional controls
    written as ``\\uXXXX`` (emoji and every other character kept as they are)."""
    return "".join(f"\\u{ord(c):04x}" if _unsafe(c) else c for c in str(text))


def _unsafe(c: str) -> bool:
    return unicodedata.category(c) in ("Cc", "Zl", "Zp") or c in BIDI_CONTROLS


def markdown(text: str) -> str:
    """``printable(text)`` with every Markdown special character backslash-escaped: one line that a
    Markdown viewer shows as the characters themselves (inside a paragraph or a table cell)."""
    return "".join("\\" + c if c in MARKDOWN_SPECIAL else c for c in printable(text))


def html(text: str) -> str:
    """``printable(text)`` escaped for HTML (``<``, ``>``, ``&`` and both quotes)."""
    return _html.escape(printable(text), quote=True)
