"""The CLI: listings, and one-line errors with a non-zero exit for bad input."""

import json
import re
import subprocess
import sys
from pathlib import Path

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
    result = runner.invoke(
        app,
        ["show", "reaching", "obstacle", "obstacle", "--robot", "arm2d", "--image", str(image), "--save-task", str(task), "--steps", "5"],
    )
    assert result.exit_code == 0, result.output
    assert image.stat().st_size > 1000 and "obstacle_1" in task.read_text()
    again = runner.invoke(app, ["show", "--task", str(task), "--steps", "2"])
    assert again.exit_code == 0 and "obstacle_1" in again.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["show", "reaching", "obstcle"], "Did you mean 'obstacle'?"),
        (["show", "--robot", "ball3d"], "Did you mean 'ball2d'?"),
        (["show", "obstacle"], "must be a base attribute"),
        (["show", "--task", "/no/such/task.toml"], "cannot read task file"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, message):
    proc = subprocess.run([sys.executable, "-m", "calnet_cli.main", *args], capture_output=True, text=True)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert len(proc.stderr.strip().splitlines()) == 1


def _fails(args, message):
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert message in result.output, result.output  # (click words a range error by version; the option is named)
    assert "Traceback" not in result.output
    return result


def test_outputs_are_never_overwritten_without_force(tmp_path):
    task = tmp_path / "task.toml"
    task.write_text("keep me")
    _fails(["show", "--save-task", str(task), "--steps", "1"], "exists; expected a new file")
    assert task.read_text() == "keep me"
    assert runner.invoke(app, ["show", "--save-task", str(task), "--steps", "1", "--force"]).exit_code == 0
    assert "ball2d" in task.read_text()
    _fails(
        ["assemble", "examples/modules/ball2d_base.safetensors", "--out", str(tmp_path), "--force"],
        "is a directory; expected a cascade file path",
    )
    assert [p.name for p in tmp_path.iterdir()] == ["task.toml"]  # no .partial left behind


@pytest.mark.parametrize(
    "args, message",
    [
        (["--random-level", "nan"], "finite"),
        (["--random-level", "2"], "less than or equal to 1"),
        (["--num-envs", "0"], "'--num-envs'"),
        (["--num-envs", "100000000"], "'--num-envs'"),
        (["--episodes", "-3"], "'--episodes'"),
    ],
)
def test_eval_options_are_checked_not_clamped(args, message):
    _fails(["eval", "examples/modules/ball2d_base.safetensors", *args], message)


def test_show_refuses_a_negative_step_count():
    _fails(["show", "--steps", "-5"], "'--steps'")


@pytest.mark.slow
def test_force_starts_a_run_folder_clean_and_never_deletes_foreign_files(tmp_path):
    run = tmp_path / "run"
    args = [
        "train",
        "base",
        "--out",
        str(run),
        "--steps",
        "2048",
        "-q",
        "-s",
        "ppo.num_envs=16",
        "-s",
        "ppo.minibatch_size=256",
        "-s",
        "checkpoint_every=1",
        "-s",
        "curriculum.enabled=false",
    ]
    assert runner.invoke(app, args).exit_code == 0
    old = sorted(p.name for p in (run / "checkpoints").glob("iter_*"))
    assert old == ["iter_00001.safetensors", "iter_00002.safetensors"]
    _fails(args, "exists and is not empty")
    shorter = [a if a != "2048" else "1024" for a in args]
    assert runner.invoke(app, [*shorter, "--force"]).exit_code == 0
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["iter_00001.safetensors", "state_00001.safetensors"]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and "NaN" not in (run / "metrics.jsonl").read_text()
    (run / "notes.txt").write_text("mine")
    _fails([*args, "--force"], "holds files calnet did not write (notes.txt)")
    assert (run / "notes.txt").read_text() == "mine" and (run / "module.safetensors").exists()


def test_a_video_renders_offscreen_with_no_display_and_no_backend_chosen(tmp_path):
    """MuJoCo reads MUJOCO_GL when it is first imported: the CLI picks EGL before that, on a
    machine without a display, so `calnet eval --video` works with neither set."""
    import os
    from pathlib import Path

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "PYOPENGL_PLATFORM")}
    module = Path(__file__).parent.parent / "examples" / "modules" / "ball2d_base.safetensors"
    video = tmp_path / "v.mp4"
    code = "import sys; from calnet_cli.main import main; sys.argv = ['calnet', *sys.argv[1:]]; main()"
    r = subprocess.run(
        [sys.executable, "-c", code, "eval", str(module), "--episodes", "2", "--video", str(video)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert video.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["eval", "examples/modules/ball2d_base.safetensors", "--episodes", "0"], "error: Invalid value for '--episodes'"),
        (["eval", "examples/modules/ball2d_base.safetensors", "--seed", "-1"], "error: Invalid value for '--seed'"),
        (["show", "reaching", "--seed", "-1"], "error: Invalid value for '--seed'"),
        (["eval", "--bogus"], "error: No such option[: ']+--bogus"),  # click 8.1 quotes it
        (["evl"], "error: No such command 'evl'"),
    ],
)
def test_a_bad_option_or_command_is_one_line_with_exit_code_2(args, expected):
    root = Path(__file__).parents[1]
    done = subprocess.run([sys.executable, "-m", "calnet_cli.main", *args], capture_output=True, text=True, cwd=root)
    assert done.returncode == 2
    assert re.match(expected, done.stderr) and done.stderr.count("\n") == 1, done.stderr  # one line, no box
    assert "--help)" in done.stderr
