"""The compiled core and the same code run as plain Python (NUMBA_DISABLE_JIT=1) agree."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import softsmc
from softsmc import SimConfig, simulate
from softsmc._jit import JIT_DISABLED
from tests.tolerances import JIT_ATOL, JIT_RTOL

CFG = dict(T=0.3, dt=1e-4, decimation=1)

SCRIPT = textwrap.dedent(
    """
    import sys, numpy as np, softsmc
    from softsmc import SimConfig, simulate
    from softsmc._jit import JIT_DISABLED
    CFG = CFG_LITERAL
    assert JIT_DISABLED, "NUMBA_DISABLE_JIT was not honoured"
    out = {}
    for name in softsmc.SCHEME_NAMES:
        r = simulate(name, config=SimConfig(**CFG))
        out[name] = r.data
        out[name + "_hist"] = r.du_hist
    np.savez(sys.argv[1], **out)
    """
).replace("CFG_LITERAL", repr(CFG))


@pytest.mark.skipif(JIT_DISABLED, reason="the suite itself runs without JIT")
def test_compiled_and_pure_python_agree(tmp_path):
    path = tmp_path / "pure.npz"
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    subprocess.run([sys.executable, "-c", SCRIPT, str(path)], check=True, env=env, timeout=300)
    pure = np.load(path)
    for name in softsmc.SCHEME_NAMES:
        compiled = simulate(name, config=SimConfig(**CFG))
        np.testing.assert_allclose(compiled.data, pure[name], rtol=JIT_RTOL, atol=JIT_ATOL, err_msg=name)
        # the jump histogram may move a sample across a bin edge, never more
        assert np.abs(compiled.du_hist - pure[name + "_hist"]).sum() <= 4, name
