"""The machine a timing was measured on, in words, for the results files that report one."""
from __future__ import annotations

import platform
import subprocess

__all__ = ["cpu_name"]


def cpu_name() -> str:
    """The CPU model (``lscpu``'s model name, else ``platform.processor()``, else "unknown")."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return platform.processor() or "unknown"
