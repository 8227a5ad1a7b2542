"""``best.toml``: a resolved simulation configuration written back as a complete TOML file.

The study's TOML reader is :func:`study.common.io.read_toml`; the standard library has no writer, and the
configuration holds only tables, scalars and flat lists, so this one is short. What it writes
loads (:func:`study.simulation.config.load`) to the same resolved configuration (tested).
"""

from __future__ import annotations

import re
from pathlib import Path

from study.explain.space import toml_value

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else f'"{k}"'


def dumps(doc: dict, header: str = "") -> str:
    """TOML text of ``doc`` (nested dicts become tables; None values are left out)."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    _table(doc, (), lines)
    return "\n".join(lines).strip() + "\n"


def _table(doc: dict, path: tuple[str, ...], lines: list[str]) -> None:
    scalars = {k: v for k, v in doc.items() if not isinstance(v, dict) and v is not None}
    tables = {k: v for k, v in doc.items() if isinstance(v, dict)}
    if path and (scalars or not tables):
        lines += ["", "[" + ".".join(_key(p) for p in path) + "]"]
    for k, v in scalars.items():
        lines.append(f"{_key(k)} = {toml_value(v)}")
    for k, v in tables.items():
        _table(v, (*path, k), lines)


def write(path: Path, doc: dict, header: str = "") -> Path:
    path.write_text(dumps(doc, header))
    return path
