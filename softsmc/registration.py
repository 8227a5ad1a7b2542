"""The registration API: what a user's own module (a plugin) calls to add parts, schemes and their gains
without editing the package (docs/architecture.md, "Adding your own controller").

    softsmc.register_observer(Observer(...))   an observer: its gains dataclass, kernels, Python reference
    softsmc.register_surface(Surface(...))     a sliding surface
    softsmc.register_law(Law(...))             a control law
    softsmc.register_scheme(SchemeSpec(...))   a scheme: one part of each kind (registered or the paper's)
    softsmc.register_gains(path_or_dict)       its gains.toml tables ([simulation.<table>], [experiment.<table>])
    softsmc.register(*items)                   any of the above, in order (parts, then schemes, then gains)
    softsmc.load_plugin(path)                  import a plugin file (what ``python -m study ... --plugin`` does)
    @softsmc.inline_kernel                     the decorator of a part's kernels (numba, inlined into every loop)

A registered part gets the next code of its kind; the record, the compiled dispatch and the batched
loop's key layout are generated from the registry (:mod:`softsmc.parts`), and the plain-Python
reference loop runs the part's reference. A scheme that is neither in the paper nor an ablation is an
*extension*: the study's tables show "n/a" where the paper has no value for it, and its gain tables are
optional per gain set (a set without them leaves it out, naming the missing table when it is asked for).
"""

from __future__ import annotations

from pathlib import Path

from softsmc._jit import inline_kernel
from softsmc.gainsets import register_gains
from softsmc.parts import Law, Observer, Surface, register_law, register_observer, register_part, register_surface
from softsmc.schemes import SchemeSpec
from softsmc.schemes import register as register_scheme

__all__ = ["Observer", "Surface", "Law", "SchemeSpec", "inline_kernel", "register", "register_observer",
           "register_surface", "register_law", "register_scheme", "register_gains", "load_plugin",
           "load_env_plugins"]  # fmt: skip


def register(*items):
    """Register parts (:class:`Observer`, :class:`Surface`, :class:`Law`), schemes (:class:`SchemeSpec`) and
    gain tables (a dict in gains.toml layout, or a TOML path), parts first, then schemes, then gains, whatever
    the order given. Returns the items. An item of another type is refused (TypeError)."""
    kinds = {"part": [], "scheme": [], "gains": []}
    for item in items:
        if isinstance(item, (Observer, Surface, Law)):
            kinds["part"].append(item)
        elif isinstance(item, SchemeSpec):
            kinds["scheme"].append(item)
        elif isinstance(item, (dict, str, Path)):
            kinds["gains"].append(item)
        else:
            raise TypeError(f"softsmc.register: cannot register {type(item).__name__} (expected an Observer, "
                            "Surface, Law, SchemeSpec, or gain tables as a dict or TOML path)")
    for part in kinds["part"]:
        register_part(part)
    for spec in kinds["scheme"]:
        register_scheme(spec)
    for tables in kinds["gains"]:
        register_gains(tables)
    return items


#: the environment variable listing the plugins loaded in this process (os.pathsep-separated paths), so that
#: worker processes spawned by the study load them too (:func:`load_env_plugins`)
PLUGINS_ENV = "SOFTSMC_PLUGINS"
_loaded: dict[str, object] = {}


def load_plugin(path: str | Path):
    """Import the Python file ``path`` as a plugin module (it registers its parts, schemes and gains when it
    runs) and return the module. Loading the same file again returns the module loaded before. Every failure
    is one ``ValueError`` naming the file: no such file, or what the module raised (a duplicate name, a bad
    gains table, any exception of its own, with its line)."""
    import hashlib
    import importlib.util
    import os
    import sys
    import traceback

    p = Path(path).expanduser()
    if not p.is_file():
        raise ValueError(f"plugin {path}: no such file")
    key = str(p.resolve())
    if key in _loaded:
        return _loaded[key]
    name = f"softsmc_plugin_{p.stem}_{hashlib.sha256(key.encode()).hexdigest()[:8]}"
    spec = importlib.util.spec_from_file_location(name, key)
    if spec is None or spec.loader is None:
        raise ValueError(f"plugin {path}: not a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # numba and pickling find the plugin's functions by their module
    try:
        spec.loader.exec_module(module)
    except BaseException as exc:  # noqa: BLE001 - reported as one line naming the file
        del sys.modules[name]
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise
        frames = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == key]
        where = f" (line {frames[-1].lineno})" if frames else ""
        raise ValueError(f"plugin {path}{where}: {type(exc).__name__}: {exc}") from None
    _loaded[key] = module
    listed = [x for x in os.environ.get(PLUGINS_ENV, "").split(os.pathsep) if x]
    if key not in listed:
        os.environ[PLUGINS_ENV] = os.pathsep.join([*listed, key])
    return module


def load_env_plugins() -> None:
    """Load the plugins :data:`PLUGINS_ENV` lists (what a spawned worker process calls before it runs a task)."""
    import os

    for path in (x for x in os.environ.get(PLUGINS_ENV, "").split(os.pathsep) if x):
        load_plugin(path)
