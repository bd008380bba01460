"""Test helper (not a test module): rewrite a model file with arrays dropped or replaced, to
build corrupted files for the loaders' error paths (tests/deploy/test_deploy.py, tests/core/test_potential.py)."""
import numpy as np


def rewrite_npz(src, dst, drop=(), **replace):
    """Copy the .npz ``src`` to ``dst`` without the arrays named in ``drop`` and with
    ``replace``'s arrays set; returns ``dst``."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k not in drop}
    arrays.update(replace)
    np.savez(dst, **arrays)
    return dst
