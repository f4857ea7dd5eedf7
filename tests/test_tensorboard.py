"""The TensorBoard event file calnet writes without TensorBoard: its checksums, its contents
against metrics.jsonl, and (where TensorBoard is installed) TensorBoard's own reader."""

import json

import pytest

from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.tensorboard import EventWriter, crc32c, read_scalars
from calnet_core.learn.train import train_base

TINY = ["total_steps=512", "ppo.num_envs=8", "ppo.rollout_steps=16", "ppo.minibatch_size=64", "ppo.epochs=1", "checkpoint_every=0"]


def test_crc32c_matches_the_standard_check_value():
    assert crc32c(b"123456789") == 0xE3069283  # the CRC-32C catalogue's check value
    assert crc32c(b"") == 0


@pytest.mark.slow
def test_a_training_with_tensorboard_logs_every_metric_of_every_iteration(tmp_path):
    cfg = TrainConfig.load(None, [*TINY, "tensorboard=true"], defaults_for("base"))
    train_base(cfg, tmp_path / "run", progress=False)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    (events,) = (tmp_path / "run").glob("events.out.tfevents.*")
    logged = read_scalars(events)
    assert [step for step, _ in logged] == [r["steps"] for r in rows] and len(rows) == 4
    for (_, scalars), row in zip(logged, rows, strict=True):
        for key in ("policy_loss", "random_level", "learning_rate", "fps"):
            assert scalars[key] == pytest.approx(row[key], rel=1e-6, abs=1e-6), key
        assert "steps" not in scalars and "level_raised" not in scalars  # the step itself, and booleans


@pytest.mark.slow
def test_no_event_file_unless_asked(tmp_path):
    train_base(TrainConfig.load(None, TINY, defaults_for("base")), tmp_path / "run", progress=False)
    assert not list((tmp_path / "run").glob("events.out.tfevents.*"))


def test_a_damaged_event_file_is_refused(tmp_path):
    writer = EventWriter(tmp_path)
    writer.add_scalars(7, {"a": 1.0, "b": float("nan")})  # NaN is not logged
    writer.close()
    assert read_scalars(writer.path) == [(7, {"a": 1.0})]
    data = bytearray(writer.path.read_bytes())
    data[-6] ^= 0xFF  # inside the last record's data
    writer.path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="fails its checksum"):
        read_scalars(writer.path)


def test_tensorboard_reads_the_file(tmp_path):
    event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    writer = EventWriter(tmp_path)
    for step in (4096, 8192):
        writer.add_scalars(step, {"success_rate": step / 8192, "violation_rate/door": 0.25})
    writer.close()
    acc = event_accumulator.EventAccumulator(str(tmp_path))
    acc.Reload()
    assert sorted(acc.Tags()["scalars"]) == ["success_rate", "violation_rate/door"]
    assert [(e.step, e.value) for e in acc.Scalars("success_rate")] == [(4096, 0.5), (8192, 1.0)]
    assert acc.Scalars("violation_rate/door")[0].value == 0.25


@pytest.mark.slow
def test_force_removes_the_event_file_with_the_run(tmp_path):
    from calnet_core.util.files import prepare_folder

    cfg = TrainConfig.load(None, [*TINY, "tensorboard=true"], defaults_for("base"))
    train_base(cfg, tmp_path / "run", progress=False)
    assert list((tmp_path / "run").glob("events.out.tfevents.*"))
    prepare_folder(tmp_path / "run", force=True)
    assert not any((tmp_path / "run").iterdir())
