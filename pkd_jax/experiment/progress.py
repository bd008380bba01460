"""Progress lines: one timestamped line a step, flushed at once (a long study is followed from
its log)."""
from __future__ import annotations

import time


def progress(msg: str) -> None:
    """Print ``[HH:MM:SS] msg`` and flush."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


__all__ = ["progress"]
