"""Where numba keeps the compiled kernels: a writable cache directory, always.

Every kernel of the project is ``@njit(cache=True)``: compiled on its first call, then
loaded from disk by later processes. A source checkout (an editable install) keeps
numba's default, ``__pycache__`` beside the sources. An installed package
(``pip install .``: the sources under ``site-packages``) must not: pip does not know
those files, leaves them when it uninstalls the package, and the directories they keep
then shadow a later editable install of it (measured: the README's two commands in one
clone, every test module failed to import ``impulsive_gym.envs``). :func:`configure`
then points ``NUMBA_CACHE_DIR`` at the user's cache directory (:func:`user_dir`), or,
where that is not writable either (a read-only home, e.g. some containers), at one in
the system's temporary directory (:func:`fallback_dir`), before any kernel module is
imported. ``NUMBA_CACHE_DIR`` is numba's setting for the whole process: other numba code
run in it caches there too.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["configure", "fallback_dir", "user_dir"]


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


def user_dir() -> Path:
    """The user's cache directory of the kernels (``$XDG_CACHE_HOME``, else ``~/.cache``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "impulsive-gym" / "numba"


def _package_dir() -> Path:
    """The directory of the kernels' sources."""
    return Path(__file__).resolve().parent


def _installed(directory: Path) -> bool:
    """Whether ``directory`` lies in an installed package (under ``site-packages``)."""
    return any(part in ("site-packages", "dist-packages") for part in directory.parts)


def configure() -> str | None:
    """Set ``NUMBA_CACHE_DIR`` for an installed package, or where numba would find none.

    Returns:
        The directory set, or None when numba's own choice stands (``NUMBA_CACHE_DIR``
        already set, or a source checkout whose ``__pycache__`` is writable) or nothing
        is writable at all (numba then says so).
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    here = _package_dir()
    if not _installed(here) and _writable(here / "__pycache__"):
        return None
    for path in (user_dir(), fallback_dir()):
        if _writable(path):
            break
    else:
        return None  # nothing writable at all: numba will say so
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    try:  # numba read its configuration already: read it again
        from numba.core import config

        config.reload_config()
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    return str(path)
