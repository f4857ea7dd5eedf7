"""calnet sweep: a grid of trainings and evaluations, bases before their attributes, one table;
failures are reported and the rest goes on; a second run skips what is done; the same on Ray."""

import json

import pytest
from typer.testing import CliRunner

from calnet_cli.main import app
from calnet_core.apps.sweep import SweepConfig, plan

TINY = """
name = "tiny"
robots = ["ball2d"]
attributes = ["obstacle", "door"]
seeds = [0]
episodes = 4

[base]
set = ["total_steps=1024", "ppo.num_envs=16", "ppo.rollout_steps=32", "ppo.minibatch_size=256",
       "curriculum.enabled=false", "checkpoint_every=0"]

[attribute.default]
set = ["total_steps=1024", "min_steps=1024", "ppo.num_envs=16", "ppo.rollout_steps=32", "ppo.minibatch_size=256",
       "compensate.weight_ramp_steps=512", "checkpoint_every=0"]

[attribute.door]
set = ["ppo.learning_rate=-1"]   # an invalid config: this run fails, the others go on
"""


def _sweep(tmp_path, text=TINY):
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def test_a_sweep_plans_bases_before_the_attributes_that_need_them(tmp_path):
    sweep = SweepConfig.load(_sweep(tmp_path, TINY.replace("seeds = [0]", "seeds = [0, 1]")))
    keys = [r.key for r in plan(sweep, tmp_path)]
    assert keys == [
        "ball2d-position-base-s0-default",
        "ball2d-position-obstacle-s0-default",
        "ball2d-position-door-s0-default",
        "ball2d-position-base-s1-default",
        "ball2d-position-obstacle-s1-default",
        "ball2d-position-door-s1-default",
    ]


def _rows(out):
    return {r["run"]: r for r in json.loads((out / "results.json").read_text())}


@pytest.mark.slow
def test_a_local_sweep_reports_failures_goes_on_and_skips_what_is_done(tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["sweep", str(_sweep(tmp_path)), "--out", str(out)])
    assert result.exit_code == 1, result.output  # one run failed
    rows = _rows(out)
    base, obstacle = rows["ball2d-position-base-s0-default"], rows["ball2d-position-obstacle-s0-default"]
    door = rows["ball2d-position-door-s0-default"]
    assert base["status"] == "done" and base["steps"] == 1024 and 0 <= base["clean_success"] <= 1
    assert obstacle["status"] == "done" and obstacle["base_alone_violation"] is not None
    assert door["status"] == "failed" and "learning_rate" in door["error"]
    assert "| ball2d-position-door-s0-default | failed:" in (out / "results.md").read_text()
    assert (out / "results.csv").read_text().count("\n") == 4
    again = CliRunner().invoke(app, ["sweep", str(_sweep(tmp_path)), "--out", str(out)])
    assert "reused" in again.output and again.output.count("reused") == 2  # the two done runs
    assert _rows(out)["ball2d-position-obstacle-s0-default"]["clean_success"] == obstacle["clean_success"]
    changed = _sweep(tmp_path, TINY.replace("episodes = 4", "episodes = 6"))  # another spec: not reused
    third = CliRunner().invoke(app, ["sweep", str(changed), "--out", str(out)])
    assert "reused" not in third.output


@pytest.mark.slow
def test_an_edited_config_file_is_trained_again_and_so_are_the_attributes_on_its_base(tmp_path):
    base_toml = tmp_path / "base.toml"
    base_toml.write_text("total_steps = 1024\n")
    text = TINY.replace('attributes = ["obstacle", "door"]', 'attributes = ["obstacle"]').replace(
        "[base]\n", '[base]\nconfig = "base.toml"\n'
    )
    out = tmp_path / "out"
    first = CliRunner().invoke(app, ["sweep", str(_sweep(tmp_path, text)), "--out", str(out)])
    assert first.exit_code == 0, first.output
    again = CliRunner().invoke(app, ["sweep", str(_sweep(tmp_path, text)), "--out", str(out)])
    assert again.output.count("reused") == 2
    base_toml.write_text("total_steps = 1024\nseed = 3\n")  # same path, new content
    edited = CliRunner().invoke(app, ["sweep", str(_sweep(tmp_path, text)), "--out", str(out)])
    assert edited.exit_code == 0, edited.output
    assert "reused" not in edited.output  # the base, and the obstacle module trained on it
    spec = json.loads((out / "ball2d-position-base-s0-default" / "result.json").read_text())["spec"]
    assert spec["config_sha256"] is not None


@pytest.mark.slow
def test_an_attribute_whose_base_failed_is_skipped(tmp_path):
    text = TINY.replace(
        '"curriculum.enabled=false", "checkpoint_every=0"]', '"curriculum.enabled=false", "checkpoint_every=0", "ppo.num_envs=0"]'
    )
    out = tmp_path / "out"
    CliRunner().invoke(app, ["sweep", str(_sweep(tmp_path, text)), "--out", str(out)])
    rows = _rows(out)
    assert rows["ball2d-position-base-s0-default"]["status"] == "failed"
    assert rows["ball2d-position-obstacle-s0-default"]["status"] == "skipped"
    assert "did not finish" in rows["ball2d-position-obstacle-s0-default"]["error"]


@pytest.mark.slow
def test_a_sweep_on_ray_gives_the_same_table(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        local, remote = tmp_path / "local", tmp_path / "ray"
        CliRunner().invoke(app, ["sweep", str(_sweep(tmp_path)), "--out", str(local)])
        result = CliRunner().invoke(app, ["sweep", str(_sweep(tmp_path)), "--out", str(remote), "--ray"])
        assert result.exit_code == 1, result.output
    finally:
        ray.shutdown()
    a, b = _rows(local), _rows(remote)
    assert a.keys() == b.keys()
    for key in a:  # a seed fixes a run wherever it runs
        assert (a[key]["status"], a[key].get("clean_success"), a[key].get("steps")) == (
            b[key]["status"],
            b[key].get("clean_success"),
            b[key].get("steps"),
        ), key


@pytest.mark.slow
def test_a_variant_can_evaluate_on_its_own_attribute_parameters(tmp_path):
    text = (
        TINY.replace('attributes = ["obstacle", "door"]', 'attributes = ["obstacle"]')
        + """
[[variants]]
name = "far"
attribute_set = ['attribute.params.between_range=[0.6, 0.8]']
eval_params = { between_range = [0.6, 0.8] }
"""
    )
    sweep = SweepConfig.load(_sweep(tmp_path, text))
    (base, obstacle) = plan(sweep, tmp_path)
    assert obstacle.eval_params == {"between_range": [0.6, 0.8]} and obstacle.key.endswith("-far")
    out = tmp_path / "out"
    assert CliRunner().invoke(app, ["sweep", str(_sweep(tmp_path, text)), "--out", str(out)]).exit_code == 0
    assert _rows(out)["ball2d-position-obstacle-s0-far"]["status"] == "done"


def test_a_run_with_workers_declares_a_cpu_for_each_to_ray(tmp_path):
    from calnet_core.apps.sweep import run_cpus

    text = TINY.replace(
        '"curriculum.enabled=false", "checkpoint_every=0"]', '"curriculum.enabled=false", "checkpoint_every=0", "workers=2"]', 1
    )
    runs = {r.key: r for r in plan(SweepConfig.load(_sweep(tmp_path, text)), tmp_path)}
    assert run_cpus(runs["ball2d-position-base-s0-default"], 1.0) == 2.0
    assert run_cpus(runs["ball2d-position-obstacle-s0-default"], 1.0) == 1.0
    assert run_cpus(runs["ball2d-position-base-s0-default"], 4.0) == 4.0
    assert run_cpus(runs["ball2d-position-door-s0-default"], 1.0) == 1.0  # its config is invalid: its row will say so
