"""The CLI: listings, and one-line errors with a non-zero exit for bad input."""

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from calnet_cli.main import app

runner = CliRunner()


def test_plugins_json_lists_robots_and_attributes():
    result = runner.invoke(app, ["plugins", "--json"])
    assert result.exit_code == 0
    data = json.loads(result.stdout)
    kinds = {(p["kind"], p["name"]) for p in data["plugins"]}
    assert {("robot", "ball2d"), ("robot", "arm2d"), ("robot", "arm3d")} <= kinds
    assert {("attribute", a) for a in ("reaching", "obstacle", "door", "speed_limit", "force_disturbance")} <= kinds
    assert all(p["distribution"] for p in data["plugins"]) and data["broken"] == []


def test_show_renders_and_writes_the_task(tmp_path):
    image, task = tmp_path / "task.png", tmp_path / "task.toml"
    result = runner.invoke(app, ["show", "reaching", "obstacle", "obstacle", "--robot", "arm2d",
                                 "--image", str(image), "--save-task", str(task), "--steps", "5"])
    assert result.exit_code == 0, result.output
    assert image.stat().st_size > 1000 and "obstacle_1" in task.read_text()
    again = runner.invoke(app, ["show", "--task", str(task), "--steps", "2"])
    assert again.exit_code == 0 and "obstacle_1" in again.stdout


@pytest.mark.parametrize("args, message", [
    (["show", "reaching", "obstcle"], "Did you mean 'obstacle'?"),
    (["show", "--robot", "ball3d"], "Did you mean 'ball2d'?"),
    (["show", "obstacle"], "must be a base attribute"),
    (["show", "--task", "/no/such/task.toml"], "cannot read task file"),
])
def test_bad_input_is_one_line_and_exit_2(args, message):
    proc = subprocess.run([sys.executable, "-m", "calnet_cli.main", *args], capture_output=True, text=True)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert len(proc.stderr.strip().splitlines()) == 1
