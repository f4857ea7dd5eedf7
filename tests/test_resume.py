"""Runs survive interruption: killed at any moment (SIGKILL) or stopped with Ctrl-C, a run resumed
with ``calnet train --resume`` ends bit for bit where the uninterrupted run with the same seed ends."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from calnet_cli.main import app
from calnet_core.policy.module import read_file

pytestmark = pytest.mark.slow  # every test here trains

SMALL = ["-q", "-s", "ppo.num_envs=16", "-s", "ppo.rollout_steps=32", "-s", "ppo.minibatch_size=256", "-s", "checkpoint_every=2"]
# the level rises every few iterations, so that the curriculum's state is part of what is resumed
RISING = ["-s", "curriculum.threshold=-1000", "-s", "curriculum.min_episodes=8", "-s", "curriculum.queue_size=8"]
# with rewards scaled, so that the scaler's running returns are part of what is resumed too
BASE = ["train", "base", "--steps", "16384", *SMALL, *RISING, "-s", "ppo.normalize_rewards=true"]
ATTRIBUTE = [
    "train",
    "attribute",
    "obstacle",
    "--on",
    "examples/modules/ball2d_base.safetensors",
    "--steps",
    "8192",
    *SMALL,
    "-s",
    "compensate.prev_noise=0.3",
    "-s",
    "compensate.prev_noise_prob=0.5",
    "-s",
    "compensate.weight_ramp_steps=4096",
]
VOLATILE = {"time", "fps", "rollout_seconds", "update_seconds"}


def _calnet(args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "calnet_cli.main", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw
    )


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    start = time.monotonic()
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - start < timeout, f"{path} did not appear"
        time.sleep(0.02)


def _same_run(a: Path, b: Path) -> None:
    ta, ma = read_file(a / "module.safetensors")
    tb, mb = read_file(b / "module.safetensors")
    assert ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)
    assert (ma["steps"], ma["iterations"], ma["random_level"], ma["weight"]) == (
        mb["steps"],
        mb["iterations"],
        mb["random_level"],
        mb["weight"],
    )
    assert mb["status"] == "complete"
    rows = [
        [{k: v for k, v in json.loads(line).items() if k not in VOLATILE} for line in (d / "metrics.jsonl").read_text().splitlines()]
        for d in (a, b)
    ]
    assert rows[0] == rows[1]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    root = tmp_path_factory.mktemp("whole")
    for name, args in (("base", BASE), ("attribute", ATTRIBUTE)):
        proc = _calnet([*args, "--out", str(root / name)])
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    levels = [json.loads(line)["random_level"] for line in (root / "base" / "metrics.jsonl").read_text().splitlines()]
    assert len(set(levels)) > 3  # the curriculum moved during the part that is resumed
    return root


def test_a_run_killed_with_sigkill_resumes_bit_identical(uninterrupted, tmp_path):
    run = tmp_path / "base"
    proc = _calnet([*BASE, "--out", str(run)])
    _wait_for(run / "checkpoints" / "state_00014.safetensors", proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (run / "module.safetensors").exists()
    result = CliRunner().invoke(app, ["train", "--resume", str(run), "-q"])
    assert result.exit_code == 0, result.output
    _same_run(uninterrupted / "base", run)


def test_ctrl_c_writes_an_interrupted_module_and_a_checkpoint_then_resumes(uninterrupted, tmp_path):
    run = tmp_path / "attribute"
    proc = _calnet([*ATTRIBUTE, "--out", str(run)])
    _wait_for(run / "checkpoints" / "state_00004.safetensors", proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "calnet train --resume" in err and "Traceback" not in err
    _, meta = read_file(run / "module.safetensors")
    assert meta["status"] == "interrupted" and 0 < meta["iterations"] < 16
    stopped = meta["iterations"]
    assert (run / "checkpoints" / f"state_{stopped:05d}.safetensors").exists()
    result = CliRunner().invoke(app, ["train", "--resume", str(run), "-q"])
    assert result.exit_code == 0, result.output
    _same_run(uninterrupted / "attribute", run)


def test_resume_needs_a_checkpoint(tmp_path):
    run = tmp_path / "run"
    result = CliRunner().invoke(
        app,
        [
            "train",
            "base",
            "--out",
            str(run),
            "--steps",
            "512",
            "-q",
            "-s",
            "ppo.num_envs=16",
            "-s",
            "ppo.minibatch_size=256",
            "-s",
            "ppo.rollout_steps=32",
            "-s",
            "checkpoint_every=0",
            "-s",
            "curriculum.enabled=false",
        ],
    )
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(app, ["train", "--resume", str(run)])
    assert result.exit_code == 2 and "no checkpoint to resume from" in result.output
    result = CliRunner().invoke(app, ["train", "--resume", str(tmp_path / "nothing")])
    assert result.exit_code == 2 and "expected a calnet run folder" in result.output
