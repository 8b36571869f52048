"""Compile the stage-2 kernels in a second process while the first compiles stage 1.

numba compiles a kernel on its first call and caches it on disk (``cache=True``); a
fresh install therefore compiles every kernel that ``impulsive-gym estimate`` runs,
one after the other, in one process: the annihilation estimator (stage 1), then the
detector and the output-error fit (stage 2). The two sets share no kernel, so on a
machine with a second core :func:`spawn` starts this module as a background process
that runs the detector and stage 2 on the same record, with typical coefficients
(:data:`TYPICAL`) in place of stage 1's, while the command compiles stage 1; when the
command reaches stage 2, numba loads those kernels from the cache (written atomically)
instead of compiling them. Where the background process is late, the command compiles
what it needs itself, as it would without it. Nothing is spawned once the cache holds
the detector, while another warm-up runs (:func:`lock_path`), on a single core, or
where ``IMPULSIVE_GYM_NO_WARMUP`` is set.

Usage (what :func:`spawn` runs): ``python -m impulsive_gym.scripts.warmup MODEL FILE
DWELL MODEL_KW_JSON``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# model unknowns of a plausible plant: the detector and the fit run, whatever they find
TYPICAL = {"a": 1.0, "g": 9.81, "m_inv": 1.0, "p2": 4.0, "a0": 0.2}
STALE_LOCK = 300.0  # [s] a warm-up's lock older than this was left by one that died


def cold() -> bool:
    """Whether numba's cache holds no compiled detector yet (a fresh install)."""
    from impulsive_gym.estimators.switching import detect_run

    try:
        index = Path(detect_run._cache._cache_file._index_path)
    except AttributeError:  # another numba's internals: do not guess
        return False
    return not index.exists()


def lock_path() -> Path:
    """The file that marks a warm-up in progress: one at a time per user and numba cache.

    Named after the cache directory (``NUMBA_CACHE_DIR``, or the sources' own
    ``__pycache__``): a warm-up into one cache does not keep another cache cold.
    """
    from numba.core import config

    from impulsive_gym.estimators._cache import _package_dir

    cache = config.CACHE_DIR or str(_package_dir())
    key = hashlib.sha1(cache.encode()).hexdigest()[:12]
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"impulsive-gym-warmup-{uid}-{key}.lock"


def _take_lock() -> bool:
    """Create the lock; False where a warm-up younger than :data:`STALE_LOCK` holds it."""
    path = lock_path()
    try:
        if time.time() - path.stat().st_mtime < STALE_LOCK:
            return False
        path.unlink()  # left by a warm-up that died
    except FileNotFoundError:
        pass
    except OSError:
        return False
    try:
        os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except OSError:
        return False
    return True


def spawn(model: str, file: Path, dwell: float, model_kw: dict) -> subprocess.Popen | None:
    """Start the background compilation of stage 2 where it can help; the process or None."""
    if os.environ.get("IMPULSIVE_GYM_NO_WARMUP") or (os.cpu_count() or 1) < 2 or not cold():
        return None
    if not _take_lock():
        return None
    cmd = [sys.executable, "-m", "impulsive_gym.scripts.warmup", model, str(file),
           repr(float(dwell)), json.dumps(model_kw)]  # fmt: skip
    try:
        return subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
    except OSError:
        lock_path().unlink(missing_ok=True)
        return None


def compile_stage2(model: str, file: Path, dwell: float, model_kw: dict) -> None:
    """Run detection and stage 2 on ``file``'s record from :data:`TYPICAL` coefficients."""
    from impulsive_gym.estimators.identify import first_detection, run_stage2
    from impulsive_gym.estimators.presets import DESIGN, design, model_description
    from impulsive_gym.estimators.switching import DEFAULT_THRESHOLD

    from .estimate import _hold, _uniform_dt, read_samples

    t, y, u = read_samples(file)
    dt = _uniform_dt(t)
    t = np.arange(len(t)) * dt
    description = model_description(model, **model_kw)
    u = np.zeros_like(y) if u is None or not description.uses_input else _hold(u)
    filt = design(description.order, dt, dwell, *DESIGN[model]).filt
    coefs = {k: TYPICAL[k] for k in description.unknowns}
    first = first_detection(model, t, y, u, description, model_kw, coefs, {}, filt, dwell,
                            DEFAULT_THRESHOLD, None, 0.02)  # fmt: skip
    run_stage2(first)


def main(argv: list[str]) -> None:
    """``MODEL FILE DWELL MODEL_KW_JSON``: :func:`compile_stage2`, any failure ignored."""
    model, file, dwell, model_kw = argv
    try:  # a warm-up that fails leaves the compiling to the command, as without one
        with contextlib.suppress(Exception):
            compile_stage2(model, Path(file), float(dwell), json.loads(model_kw))
    finally:
        lock_path().unlink(missing_ok=True)


if __name__ == "__main__":  # pragma: no cover - run by spawn()
    main(sys.argv[1:])
