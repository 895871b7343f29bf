"""The server's first lesson imports no module: what a lesson's code loads on first use is loaded
with the server (``gal_ppl.serve.session``), so the first lesson costs what the others do."""

from __future__ import annotations

import subprocess
import sys


def test_the_server_module_loads_what_numpy_unique_imports_on_first_use():
    code = ("import sys, numpy as np\n"
            "import gal_ppl.serve.session\n"
            "before = set(sys.modules)\n"
            "np.unique(np.array([0.5, 0.25, 0.5]))\n"
            "print(sorted(set(sys.modules) - before))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout

