"""The report's prose, kept in ``text.md`` beside this file: one named section per paragraph.

A section starts at a line ``<!-- name -->`` and runs to the next one. Its lines are
joined with spaces into one paragraph, except that a line starting with ``- `` starts a
new list item (items are returned one per line); ``{name}`` fields are filled in with
:meth:`str.format`.
"""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path
from typing import Any

TEXT_FILE = Path(__file__).with_name("text.md")
_MARKER = re.compile(r"^<!-- ([\w-]+) -->$")


@cache
def sections(path: Path = TEXT_FILE) -> dict[str, str]:
    """Every section of ``path``: name -> its text, paragraph lines joined, list items one per line."""
    found: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in path.read_text().splitlines():
        hit = _MARKER.match(line.strip())
        if hit:
            current = found.setdefault(hit.group(1), [])
        elif current is not None and line.strip():
            current.append(line.strip())
    return {name: _join(lines) for name, lines in found.items()}


def _join(lines: list[str]) -> str:
    items: list[str] = []
    for line in lines:
        if line.startswith("- ") or not items:
            items.append(line)
        else:
            items[-1] += " " + line
    return "\n".join(items)


def text(name: str, **values: Any) -> str:
    """The section ``name`` of ``text.md`` with its ``{fields}`` filled in from ``values``."""
    return sections()[name].format(**values)
