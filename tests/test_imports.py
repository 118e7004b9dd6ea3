"""Import hygiene: the model and the LightningModule load without OpenCV, plotting or the dataset readers."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from train_helpers import REPO

HEAVY = ("cv2", "matplotlib", "roadsfm.data.kitti", "roadsfm.evaluation.baselines", "roadsfm.evaluation.report")

# One fresh interpreter imports, in turn, the models, Lightning, the LightningModule and a name of the
# evaluation package, and reports what each step added to sys.modules.
STEPS = {
    "models": "import roadsfm.models",
    "lightning": "import lightning",
    "module": "import roadsfm.module",
    "evaluation": "import roadsfm.evaluation; roadsfm.evaluation.read_pose_file",
}
SCRIPT = "\n".join(
    ["import sys, json", "added = {}"]
    + [f"before = set(sys.modules)\n{code}\nadded[{name!r}] = sorted(set(sys.modules) - before)" for name, code in STEPS.items()]
    + ["print(json.dumps(added))"]
)


@pytest.fixture(scope="module")
def added() -> dict[str, list[str]]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def heavy(modules: list[str]) -> list[str]:
    return [m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY)]


def test_importing_the_models_pulls_in_no_opencv_plotting_or_kitti_readers(added):
    assert "roadsfm.models.depth" in added["models"]
    assert heavy(added["models"]) == []


def test_importing_the_lightning_module_adds_nothing_heavy_beyond_lightning(added):
    # Lightning itself brings matplotlib (torchmetrics.utilities.plot), so the module is measured after it
    assert "roadsfm.evaluation.depth" in added["module"]  # the validation metrics do reach the depth scorer
    assert heavy(added["module"]) == []


def test_the_evaluation_package_imports_a_module_on_first_use_of_its_names(added):
    assert "roadsfm.evaluation.odometry" in added["evaluation"]  # read_pose_file's module, and nothing heavy
    assert heavy(added["evaluation"]) == []
