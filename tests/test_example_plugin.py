"""The example third-party attribute package, installed into a fresh virtual environment."""

import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).parents[1] / "examples" / "calnet-keepout"


@pytest.fixture(scope="module")
def plugin_venv(tmp_path_factory):
    """A new venv that sees this environment's packages (calnet, mujoco...) through a .pth file,
    with the example installed into it by pip, exactly as a user would."""
    root = tmp_path_factory.mktemp("venv")
    venv.create(root, with_pip=True)
    python = root / "bin" / "python"
    purelib = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], capture_output=True, text=True, check=True
    ).stdout.strip()
    parents = {sysconfig.get_paths()["purelib"], *site.getsitepackages()}
    # addsitedir, not a plain path line, so that the parent's own .pth files (an editable
    # install of calnet) are processed too
    lines = "".join(f"import site; site.addsitedir({p!r})\n" for p in sorted(parents))
    (Path(purelib) / "calnet_parent.pth").write_text(lines)
    # --no-deps: calnet itself comes through the .pth; the build backend is fetched as usual
    subprocess.run(
        [python, "-m", "pip", "install", "--quiet", "--no-deps", str(EXAMPLE)], check=True, env={**os.environ, "PIP_NO_INPUT": "1"}
    )
    return python


@pytest.mark.slow
def test_installed_plugin_is_listed_and_composes(plugin_venv):
    listing = subprocess.run([plugin_venv, "-m", "calnet_cli.main", "plugins", "--json"], capture_output=True, text=True, check=True)
    data = json.loads(listing.stdout)
    (entry,) = [p for p in data["plugins"] if p["name"] == "keep_out"]
    assert entry["kind"] == "attribute" and entry["distribution"] == "calnet-keepout"
    assert entry["version"] == "0.1.0" and data["broken"] == []
    code = """
import numpy as np
from calnet_core import BatchEnv, simple_task
env = BatchEnv(simple_task("ball2d", "reaching", "keep_out", random_level=0.0), num_envs=4, seed=0)
obs, _ = env.reset()
inside = 0
for _ in range(40):  # the zone lies halfway between home and target: drive straight through it
    obs, reward, *_ , info = env.step(np.ones((4, 2)))
    inside += info["violation"]["keep_out"].sum()
    assert np.allclose(reward, sum(info["reward_terms"].values()))
assert obs["keep_out"].shape == (4, 12) and inside > 0, inside
print("ok")
"""
    run = subprocess.run([plugin_venv, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    refused = subprocess.run(
        [plugin_venv, "-m", "calnet_cli.main", "show", "reaching", "keep_out", "--robot", "arm3d"], capture_output=True, text=True
    )
    assert refused.returncode == 2 and "needs a planar robot" in refused.stderr


def test_an_importable_but_uninstalled_plugin_is_not_discovered(tmp_path):
    """Entry points are the only door: with the package importable (on PYTHONPATH) but not
    installed (no metadata beside it), its attribute is not listed, while an installed one is
    (the test above)."""
    shutil.copytree(EXAMPLE / "calnet_keepout", tmp_path / "calnet_keepout")  # the code alone, no *.egg-info
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    importable = subprocess.run(
        [sys.executable, "-c", "import calnet_keepout; print(calnet_keepout.KeepOut.name)"], capture_output=True, text=True, env=env
    )
    assert importable.returncode == 0 and importable.stdout.strip() == "keep_out", importable.stderr
    listing = subprocess.run(
        [sys.executable, "-m", "calnet_cli.main", "plugins", "--json"], capture_output=True, text=True, check=True, env=env
    )
    assert "keep_out" not in {p["name"] for p in json.loads(listing.stdout)["plugins"]}
