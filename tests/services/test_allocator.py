"""services/allocator.py: glibc's allocator is set up before anything starts a thread."""

from __future__ import annotations

import subprocess
import sys

from propid.services import allocator


def test_the_allocator_is_configured_before_numpy_is_imported() -> None:
    # numpy's BLAS starts threads at import, and a thread is bound to an arena at its first
    # allocation: the package's __init__ must run configure() first
    code = (
        "import sys; import propid.services.cli; m = list(sys.modules); "
        "print(m.index('propid.services.allocator') < m.index('numpy'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "True", out.stderr


def test_configure_and_trim_take_effect_on_glibc() -> None:
    assert allocator.configure() is True  # idempotent; this machine runs glibc
    assert isinstance(allocator.trim(), bool)
