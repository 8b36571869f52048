"""The kernels' numba cache: a writable directory wherever the package is installed."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from impulsive_gym.estimators import _cache

ROOT = Path(__file__).resolve().parents[1]
PROBE = (
    "import numpy as np\n"
    "from impulsive_gym.estimators import make_estimator\n"
    "e = make_estimator('thermostat', 0.02)\n"
    "e.run(np.arange(200) * 0.02, np.sin(np.arange(200) * 0.02))\n"
    "import os; print(os.environ.get('NUMBA_CACHE_DIR', ''))\n"
)


def test_numba_cache_dir_set_by_the_user_is_kept(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert _cache.configure() is None
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path)


def test_the_package_cache_is_used_where_it_is_writable(monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert _cache.configure() is None  # this checkout's __pycache__ is writable


def test_an_installed_package_caches_in_the_user_cache_not_beside_its_sources(
    monkeypatch, tmp_path
):
    # pip leaves files it did not install (numba's index and data files beside the
    # sources) when it uninstalls, and their directories then shadow an editable install
    pkg = tmp_path / "lib" / "python3.11" / "site-packages" / "impulsive_gym" / "estimators"
    pkg.mkdir(parents=True)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(_cache, "_package_dir", lambda: pkg)
    from numba.core import config

    try:
        assert _cache.configure() == str(tmp_path / "cache" / "impulsive-gym" / "numba")
        assert os.environ["NUMBA_CACHE_DIR"] == config.CACHE_DIR
        assert not (pkg / "__pycache__").exists()
    finally:
        monkeypatch.delenv("NUMBA_CACHE_DIR")
        config.reload_config()


def test_where_nothing_is_writable_the_temp_dir_is_used(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(_cache, "fallback_dir", lambda: tmp_path / "fallback")
    monkeypatch.setattr(_cache, "_writable", lambda d: d == tmp_path / "fallback")
    from numba.core import config

    try:
        assert _cache.configure() == str(tmp_path / "fallback")
        assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "fallback")
        assert str(tmp_path / "fallback") == config.CACHE_DIR  # numba read it again
    finally:
        monkeypatch.delenv("NUMBA_CACHE_DIR")
        config.reload_config()


def _nobody_runs_python() -> bool:
    if not (hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("runuser")):
        return False
    probe = ["runuser", "-u", "nobody", "--", sys.executable, "-c", "pass"]
    return subprocess.run(probe, capture_output=True).returncode == 0


@pytest.mark.skipif(
    not _nobody_runs_python(),
    reason="needs root, runuser and an interpreter the user 'nobody' may run",
)
def test_a_read_only_install_without_a_writable_home_caches_in_the_temp_dir(tmp_path):
    # the package copied to a directory only root can write, run as 'nobody' whose home
    # is not writable either: numba has no place of its own, configure() gives it one
    site = tmp_path / "site"
    pkg = site / "impulsive_gym"
    for layer in ("estimators", "envs", "agents", "scripts"):
        shutil.copytree(ROOT / layer, pkg / layer, ignore=shutil.ignore_patterns("__pycache__"))
    os.chmod(tmp_path, 0o755)
    fallback = _cache.fallback_dir().with_name("impulsive-gym-numba-65534")
    shutil.rmtree(fallback, ignore_errors=True)
    env = {
        "PATH": os.environ.get("PATH", ""),
        "HOME": "/nonexistent",
        "PYTHONPATH": str(site),
        "PYTHONDONTWRITEBYTECODE": "1",
    }
    result = subprocess.run(
        ["runuser", "-u", "nobody", "--", sys.executable, "-c", PROBE],
        capture_output=True,
        text=True,
        env=env,
        cwd="/",
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().splitlines()[-1] == str(fallback)
    assert any(fallback.rglob("*.nbi")), "no kernel was cached in the fallback directory"
    assert not any(pkg.rglob("*.nbi"))  # nothing written into the read-only install
