"""Whole numbers as a user types them: on a command line, in an environment variable, in a header.

``int()`` takes more than a user means (``1_000``, ``+5``, `` 5``, ``٣``: any Unicode digit) and raises
its own error past 4,300 digits; ``str.isdigit`` says yes to ``²``, which ``int()`` then refuses.  Every
such number here is read by ``whole_number``: ASCII digits only, compared by length before ``int()`` so
that no length of input reaches Python's limit.
"""
from __future__ import annotations


def whole_number(text: str, maximum: int) -> int | None:
    """``text`` (ASCII digits only, leading zeros allowed) as an int from 0 to ``maximum``; None for
    anything else: not such digits, or beyond ``maximum``."""
    if not (isinstance(text, str) and text and text.isascii() and text.isdigit()):
        return None
    digits = text.lstrip("0") or "0"
    if len(digits) > len(str(maximum)):
        return None
    value = int(digits)
    return value if value <= maximum else None
