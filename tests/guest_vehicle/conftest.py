"""What the tests inside the vehicle guest share (tools/vm.py boots it with systemd as PID 1 and the
checkout installed at /opt/vtrack; tests/test_vm.py collects the results)."""

from __future__ import annotations

from pathlib import Path

import pytest

if Path("/proc/1/comm").read_text().strip() != "systemd" or not Path("/opt/vtrack/.venv").is_dir():
    pytest.skip("vehicle tests run in the vehicle guest (systemd as PID 1, vtrack in /opt/vtrack; "
                "tests/test_vm.py boots it)", allow_module_level=True)
