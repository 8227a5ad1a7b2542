"""Reading the shipped config files the way a person does: the commented defaults.

The files state only what differs from the schema; every other default stands as a
commented ``# key = value`` line, and tests hold each equal to the schema's default.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path


def commented_defaults(path: Path) -> dict[tuple[str, str], object]:
    """``(section, key) -> value`` of every ``# key = value`` line of a TOML file."""
    out, section = {}, None
    for line in Path(path).read_text().splitlines():
        head = re.match(r"^\[([\w.-]+)\]", line)
        if head:
            section = head.group(1)
            continue
        m = re.match(r"^# (\w+) = (.*)$", line)
        if m and section:
            text, value = m.group(2), None
            # the value ends where its own comment starts (a '#' outside a string)
            for cut in [i for i, c in enumerate(text) if c == "#"] + [len(text)]:
                try:
                    value = tomllib.loads(f"v = {text[:cut].strip()}")["v"]
                    break
                except tomllib.TOMLDecodeError:
                    continue
            out[section, m.group(1)] = value
    return out
