"""Where numba keeps the compiled kernels: a writable cache directory, always.

Every kernel of the project is ``@njit(cache=True)``: compiled on its first call, then
loaded from disk by later processes. numba looks for a cache directory in this order:
``NUMBA_CACHE_DIR`` if set; ``__pycache__`` beside the source (an editable install, or
``pip install .`` into a writable ``site-packages``); the user-wide cache
(``~/.cache/numba``, for a read-only install). Where none of them is writable (a
read-only install and no writable home, e.g. some containers), numba refuses to create
the functions at import. :func:`configure` then points ``NUMBA_CACHE_DIR`` at a
directory in the system's temporary directory, before any kernel module is imported.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["configure", "fallback_dir"]


def _writable(directory: Path) -> bool:
    """Whether files can be created in ``directory`` (made if missing)."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError:
        return False
    return True


def fallback_dir() -> Path:
    """The last-resort cache directory, one per user in the temporary directory."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"impulsive-gym-numba-{uid}"


def configure() -> str | None:
    """Set ``NUMBA_CACHE_DIR`` to :func:`fallback_dir` where numba would find none.

    Returns:
        The directory set, or None when numba's own choice stands (``NUMBA_CACHE_DIR``
        already set, or the package's ``__pycache__`` or the user-wide cache writable).
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    here = Path(__file__).resolve().parent
    user = Path(os.path.expanduser("~")) / ".cache" / "numba"
    if _writable(here / "__pycache__") or _writable(user):
        return None
    path = fallback_dir()
    if not _writable(path):
        return None  # nothing writable at all: numba will say so
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    try:  # numba read its configuration already: read it again
        from numba.core import config

        config.reload_config()
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    return str(path)
