"""common/ in two layers (common/__init__.py lists them): the algorithm's files import only each other, numpy,
torch and the standard library, so they copy alone into other code; the run's files may import the algorithm's,
never the other way round; and a script copied with common/ and nothing else of the repository runs."""

import ast
import os
import shutil
import subprocess
import sys

import pytest

from conftest import ROOT
from helpers import SMOKE

ALGORITHM = ["sum_tree.py", "buffer.py", "loss_weights.py", "networks.py", "lfiw.py", "shaping.py"]
RUN = ["checkpoint.py", "logs.py", "evaluation.py", "envs.py"]


def imported(path) -> set:
    """The top-level module names (`common.x` as itself) that a file imports."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            names.add(node.module)
    return {name if name.startswith("common.") else name.split(".")[0] for name in names}


def test_the_layers_name_every_file_of_common():
    assert sorted(p.name for p in (ROOT / "common").glob("*.py")) == sorted([*ALGORITHM, *RUN, "__init__.py"])
    listed = (ROOT / "common" / "__init__.py").read_text()
    assert all(name in listed for name in ALGORITHM + RUN)


@pytest.mark.parametrize("name", ALGORITHM + ["__init__.py"])
def test_the_algorithm_layer_imports_only_itself_numpy_and_torch(name):
    allowed = {"numpy", "torch", "common", *(f"common.{f[:-3]}" for f in ALGORITHM)}
    outside = {m for m in imported(ROOT / "common" / name) if m not in allowed and m not in sys.stdlib_module_names}
    assert not outside, f"common/{name} imports {sorted(outside)}"


def test_the_algorithm_layer_copies_alone(tmp_path):
    """Its files alone in a fresh folder import, and a buffer on them samples: nothing of the run is needed."""
    (tmp_path / "common").mkdir()
    for name in ALGORITHM + ["__init__.py"]:
        shutil.copy(ROOT / "common" / name, tmp_path / "common" / name)
    code = ("import common, common.lfiw, common.shaping\n"
            "rb = common.ReplayBuffer(8, (3,), (1,), 'cpu', prioritized=True)\n"
            "rb.add([[0., 1., 2.]], [[1., 2., 3.]], [[0.5]], [1.], [False])\n"
            "print(common.__file__, tuple(rb.sample(2, 0.4).obs.shape))")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # this folder's common/, not the repository's
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split() == [str(tmp_path / "common" / "__init__.py"), "(2,", "3)"]


def test_a_script_copied_with_common_alone_runs(tmp_path):
    shutil.copytree(ROOT / "common", tmp_path / "common", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "maper_sac.py", tmp_path)
    flags = [*SMOKE, "--total-timesteps", "300", "--eval-episodes", "0", "--run-name", "copy"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run([sys.executable, "maper_sac.py", *flags], cwd=tmp_path, env=env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert (tmp_path / "runs" / "copy").is_dir()
