"""Where the shipped data is on disk: the package ``softsmc.data`` (the repository's ``data/`` folder).

``pyproject.toml`` maps ``softsmc.data`` to ``data/``, so an editable install reads the committed
folder in place and a wheel carries a copy inside the package. Nothing here runs at import.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from functools import lru_cache
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

DATA_PACKAGE = "softsmc.data"


@lru_cache(maxsize=1)
def package_data_dir() -> Path:
    """The folder of ``softsmc.data`` as a real path (a zipped install is copied out once per process)."""
    try:
        root = files(DATA_PACKAGE)
    except ModuleNotFoundError as exc:  # an editable install made before pyproject.toml mapped data/
        raise FileNotFoundError(
            f"package data {DATA_PACKAGE} not installed: reinstall softsmc (pip install -e .) or set SOFTSMC_DATA "
            "to the project's data/ folder"
        ) from exc
    if isinstance(root, Path):
        return root
    # importlib.resources.as_file takes folders only from Python 3.12 on: copy the tree out by hand.
    tmp = Path(tempfile.mkdtemp(prefix="softsmc-data-"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    _copy_tree(root, tmp)
    return tmp


def _copy_tree(src: Traversable, dst: Path) -> None:
    for item in src.iterdir():
        if item.is_dir():
            if item.name != "__pycache__":
                (dst / item.name).mkdir()
                _copy_tree(item, dst / item.name)
        else:
            (dst / item.name).write_bytes(item.read_bytes())
