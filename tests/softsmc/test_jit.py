"""The numba cache policy: nothing happens at import; the first build chooses the folder and enables it."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from softsmc._jit import JIT_DISABLED

SCRIPT = textwrap.dedent(
    """
    import os, sys
    cache = sys.argv[1]
    import softsmc
    from softsmc import _jit, core
    assert not os.path.exists(cache), "importing softsmc touched the cache folder"
    assert _jit.enable_cache() == cache  # what build calls before the loop first compiles
    assert os.path.isdir(cache), "enabling the cache did not prepare its folder"
    assert core.closed_loop.stats.cache_path.startswith(cache)
    """
)


@pytest.mark.skipif(JIT_DISABLED, reason="no compiled code, no cache")
def test_import_does_no_io_and_build_enables_the_cache(tmp_path):
    cache = tmp_path / "numba-cache"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    subprocess.run([sys.executable, "-c", SCRIPT, str(cache)], env=env, timeout=300, check=True)
