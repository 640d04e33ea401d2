"""Where the rerun viewer is: `vtrack demo --viewer` spawns it and `vtrack review` opens a recording in it."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

from harness.errors import EXIT_ERROR, CliError


def rerun_binary() -> str:
    """rerun-sdk's viewer binary itself, else a `rerun` on PATH.

    Not the venv's `rerun` script: that is a Python wrapper that would leave the viewer running when
    it is terminated.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        bundled = Path(spec.origin).with_name("rerun")
        if bundled.is_file():
            return str(bundled)
    found = shutil.which("rerun")
    if found is None:
        raise CliError("the rerun viewer is not installed (pip install rerun-sdk==0.41.0)", EXIT_ERROR)
    return found
