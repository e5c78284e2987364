"""Scene forecasters as TensorDictModules: keys, shapes, values, checkpoints."""

from __future__ import annotations

import dataclasses
import doctest
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from tensordict.nn import TensorDictModuleBase

from hpnet_marl.checkpoint import SHIPPED_CHECKPOINTS
from hpnet_marl.forecaster import (
    ConstantVelocityForecaster,
    HPNetForecaster,
    SceneForecaster,
    WindowStream,
)
from hpnet_marl.streams import ConstantVelocityStream
from prediction import HPNet, HPNetConfig
from prediction.baselines import constant_velocity
from prediction.data import collate_scenes, scene_to_sample
from prediction.synthetic import random_batch, random_scene

TINY = HPNetConfig(hidden_dim=16, num_heads=2, num_tfa_layers=1, ff_multiplier=1, dropout=0.0)


@pytest.fixture(scope="module")
def tiny_model() -> HPNet:
    torch.manual_seed(0)
    return HPNet(TINY).eval()


def test_cv_forecaster_is_a_module_writing_the_last_step() -> None:
    batch = random_batch(np.random.default_rng(0), batch_size=2, num_agents=5, num_frames=10)
    forecaster = ConstantVelocityForecaster()
    assert isinstance(forecaster, TensorDictModuleBase)
    out = forecaster(batch.clone())
    assert out["forecast", "trajectory"].shape == (2, 6, 5, 30, 2)
    assert out["forecast", "probs"].shape == (2, 6)
    reference = constant_velocity(batch)
    torch.testing.assert_close(out["forecast", "trajectory"], reference["trajectory"][:, 9])
    torch.testing.assert_close(out["forecast", "probs"].sum(-1), torch.ones(2))


def test_cv_stream_equals_the_batch_module_in_map_metres() -> None:
    scene = random_scene(np.random.default_rng(1), num_agents=4, num_frames=2, partial_fraction=0)
    streamed = ConstantVelocityStream().step(scene)
    batched = ConstantVelocityForecaster().forecast_scene(scene)
    np.testing.assert_allclose(streamed.trajectory, batched.trajectory, atol=1e-3)
    np.testing.assert_allclose(streamed.probs, batched.probs, atol=1e-6)
    assert streamed.track_ids == batched.track_ids
    # mode 0 keeps the velocity: 1 s ahead = position + velocity
    expected = scene.agents.position[:, -1] + 1.0 * scene.agents.velocity[:, -1]
    np.testing.assert_allclose(streamed.trajectory[0, :, 9], expected, atol=1e-4)


def test_hpnet_forecaster_keeps_the_models_last_step(tiny_model: HPNet) -> None:
    batch = random_batch(np.random.default_rng(2), batch_size=2, num_agents=4, num_frames=10)
    forecaster = HPNetForecaster(tiny_model)
    with torch.no_grad():
        out = forecaster(batch.clone())
        direct = tiny_model(batch, num_steps=10)
    torch.testing.assert_close(out["forecast", "trajectory"], direct["trajectory"][:, -1])
    torch.testing.assert_close(
        out["forecast", "probs"], torch.softmax(direct["logits"][:, -1], dim=-1)
    )


def test_hpnet_forecaster_reads_the_lane_bounds_when_switched_on() -> None:
    torch.manual_seed(0)
    model = HPNet(dataclasses.replace(TINY, lane_boundaries=True, lane_hops=2)).eval()
    forecaster = HPNetForecaster(model)
    assert {("lane", "left_bound"), ("lane", "right_bound")} <= set(forecaster.in_keys)
    assert ("lane", "left_bound") not in HPNetForecaster(HPNet(TINY)).in_keys
    batch = random_batch(np.random.default_rng(2), batch_size=2, num_agents=4, num_frames=10)
    with torch.no_grad():
        out = forecaster(batch.clone())
        direct = model(batch, num_steps=10)
    torch.testing.assert_close(out["forecast", "trajectory"], direct["trajectory"][:, -1])


def test_forecast_scene_is_in_map_metres(tiny_model: HPNet) -> None:
    scene = random_scene(np.random.default_rng(3), num_agents=3, num_frames=10)
    batch = collate_scenes([scene_to_sample(scene, with_future=False)])
    with torch.no_grad():
        direct = tiny_model(batch)["trajectory"][0, -1].double() + batch["origin"][0]
    got = HPNetForecaster(tiny_model).forecast_scene(scene)
    valid = scene.agents.valid[:, -1]
    np.testing.assert_allclose(got.trajectory[:, valid], direct[:, valid].numpy(), atol=1e-3)
    np.testing.assert_array_equal(got.valid, valid)


def test_from_checkpoint_round_trip_and_errors(tmp_path, tiny_model: HPNet) -> None:
    path = tmp_path / "model.pt"
    torch.save(
        {"format": 1, "model": tiny_model.state_dict(), "model_config": TINY.to_dict(), "epoch": 3},
        path,
    )
    loaded = HPNetForecaster.from_checkpoint(path)
    assert loaded.model.config == TINY
    for name, value in tiny_model.state_dict().items():
        torch.testing.assert_close(loaded.model.state_dict()[name], value)
    torch.save({"model": tiny_model.state_dict()}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"bad\.pt: checkpoint has no model_config"):
        HPNetForecaster.from_checkpoint(tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="no such checkpoint"):
        HPNetForecaster.from_checkpoint(tmp_path / "missing.pt")
    other = HPNetConfig(hidden_dim=8, num_heads=2, num_tfa_layers=1).to_dict()
    torch.save({"model": tiny_model.state_dict(), "model_config": other}, tmp_path / "mix.pt")
    with pytest.raises(ValueError, match="weights do not fit"):
        HPNetForecaster.from_checkpoint(tmp_path / "mix.pt")


def test_the_packaged_default_checkpoint_loads_and_forecasts() -> None:
    from hpnet_marl.checkpoint import DEFAULT_CHECKPOINT

    assert DEFAULT_CHECKPOINT.stat().st_size < 5_000_000  # a few MB at most
    forecaster = HPNetForecaster.default()
    # The quickstart's model: configs/model/small.yaml with configs/quickstart.yaml's overrides
    # (no dropout, the constant-velocity modes as the proposal's prior).
    configs = Path(__file__).resolve().parents[2] / "configs"
    small = HPNetConfig.from_yaml(configs / "model/small.yaml")
    overrides = yaml.safe_load((configs / "quickstart.yaml").read_text())["model"]
    assert overrides == {"dropout": 0.0, "trajectory_prior": "constant_velocity_modes"}
    assert forecaster.model.config == dataclasses.replace(small, **overrides)
    assert not forecaster.model.training
    assert forecaster.state_dict().keys() == {
        f"model.{name}" for name in forecaster.model.state_dict()
    }  # the weights once, not also under the predictor
    scene = random_scene(np.random.default_rng(4), num_agents=5, num_frames=10)
    got = forecaster.forecast_scene(scene)
    assert got.trajectory.shape == (6, 5, 30, 2) and np.isfinite(got.trajectory).all()
    assert got.probs.sum() == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize("name", sorted(SHIPPED_CHECKPOINTS))
def test_every_shipped_checkpoint_loads_by_name_and_forecasts(name: str) -> None:
    assert SHIPPED_CHECKPOINTS[name].stat().st_size < 5_000_000
    forecaster = HPNetForecaster.pretrained(name)
    assert not forecaster.model.training
    scene = random_scene(np.random.default_rng(5), num_agents=4, num_frames=10)
    got = forecaster.forecast_scene(scene)
    assert got.trajectory.shape == (6, 4, 30, 2) and np.isfinite(got.trajectory).all()


def test_the_default_on_real_maps_is_the_real_data_checkpoint() -> None:
    def weights(forecaster: HPNetForecaster) -> dict[str, torch.Tensor]:
        return forecaster.model.state_dict()

    real, procedural = HPNetForecaster.pretrained("interaction"), HPNetForecaster.default()
    on_real_maps = HPNetForecaster.default("interaction_v0")
    on_procedural = HPNetForecaster.default("intersection_v0")
    for key, value in weights(on_real_maps).items():
        torch.testing.assert_close(value, weights(real)[key], rtol=0, atol=0)
    for key, value in weights(on_procedural).items():
        torch.testing.assert_close(value, weights(procedural)[key], rtol=0, atol=0)
    assert any(
        not torch.equal(value, weights(procedural)[key]) for key, value in weights(real).items()
    )
    with pytest.raises(ValueError, match="expected one of \\['interaction', 'procedural'\\]"):
        HPNetForecaster.pretrained("highway")


def test_out_keys_are_configurable_and_the_values_the_same(tiny_model: HPNet) -> None:
    batch = random_batch(np.random.default_rng(6), batch_size=2, num_agents=4, num_frames=10)
    custom_keys = [("hpnet", "trajectory"), "hpnet_probs"]
    custom = HPNetForecaster(tiny_model, out_keys=custom_keys)
    assert custom.out_keys == custom_keys
    with torch.no_grad():
        default_out = HPNetForecaster(tiny_model)(batch.clone())
        custom_out = custom(batch.clone())
    assert "forecast" not in custom_out
    assert torch.equal(custom_out["hpnet", "trajectory"], default_out["forecast", "trajectory"])
    assert torch.equal(custom_out["hpnet_probs"], default_out["forecast", "probs"])
    scene = random_scene(np.random.default_rng(7), num_agents=3, num_frames=10)
    np.testing.assert_array_equal(
        custom.forecast_scene(scene).trajectory,
        HPNetForecaster(tiny_model).forecast_scene(scene).trajectory,
    )
    with pytest.raises(ValueError, match="out_keys: expected two keys"):
        ConstantVelocityForecaster(out_keys=["trajectory"])


def test_the_predictor_sees_only_the_in_keys_and_select_out_keys_applies() -> None:
    batch = random_batch(np.random.default_rng(8), batch_size=2, num_agents=3, num_frames=10)
    seen: list[set] = []

    def predict(scene_batch):
        seen.append(set(scene_batch.keys(include_nested=True, leaves_only=True)))
        return constant_velocity(scene_batch)

    in_keys = [("agent", "position"), ("agent", "velocity")]
    forecaster = SceneForecaster(predict, in_keys=in_keys, num_modes=6)
    out = forecaster(batch.clone())
    assert seen == [set(in_keys)]
    torch.testing.assert_close(
        out["forecast", "trajectory"], constant_velocity(batch)["trajectory"][:, -1]
    )
    forecaster.select_out_keys(("forecast", "probs"))
    out = forecaster(batch.clone())
    assert ("forecast", "probs") in out and ("forecast", "trajectory") not in out
    scene = random_scene(np.random.default_rng(9), num_agents=3, num_frames=10)
    assert forecaster.forecast_scene(scene).trajectory.shape == (6, 3, 30, 2)


def test_stream_honours_its_argument() -> None:
    """A plain batch predictor has no streaming form: asking for one is an error, the window
    stream feeds it ``window`` frames; the subclasses stream when asked to."""
    plain = SceneForecaster(constant_velocity, [("agent", "position")], num_modes=6, window=3)
    with pytest.raises(ValueError, match=r"no streaming form.*streaming=False"):
        plain.stream(streaming=True)
    window = plain.stream(streaming=False)
    assert isinstance(window, WindowStream) and window.num_frames == 3
    cv = ConstantVelocityForecaster()
    assert isinstance(cv.stream(streaming=True), ConstantVelocityStream)
    assert isinstance(cv.stream(streaming=False), WindowStream)
    assert cv.stream(streaming=False).num_frames == 1


def test_the_docstring_example_runs() -> None:
    import hpnet_marl.forecaster

    results = doctest.testmod(hpnet_marl.forecaster)
    assert results.attempted >= 3 and results.failed == 0
