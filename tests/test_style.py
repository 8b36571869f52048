"""The code base is ruff clean and the layers import only downward."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["estimators", "envs", "agents", "scripts"]  # each may import only those before it


def test_ruff_check_is_clean():
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    result = subprocess.run([ruff, "check", str(ROOT)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("layer", LAYERS)
def test_imports_point_down_the_layers(layer):
    allowed = set(LAYERS[: LAYERS.index(layer) + 1])
    for path in (ROOT / layer).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                parts = name.split(".")
                if parts[0] == "impulsive_gym" and len(parts) > 1:
                    assert parts[1] in allowed, f"{path.name} imports {name}"
                if layer == "estimators":
                    assert parts[0] not in {"gymnasium", "stable_baselines3", "torch", "pymunk"}, (
                        f"{path.name} imports {name}: estimators are numpy, scipy and numba"
                    )
