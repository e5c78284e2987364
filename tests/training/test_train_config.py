"""TrainConfig: YAML loading, typed key=value overrides, unknown keys listed."""

from __future__ import annotations

from pathlib import Path

import pytest

from prediction import HPNetConfig
from training.config import TrainConfig

REPO = Path(__file__).resolve().parents[2]


def test_overrides_are_parsed_by_field_type() -> None:
    config = TrainConfig().with_overrides(
        [
            "epochs=3",
            "lr=1e-3",
            "data_root=none",
            "output=/tmp/x",
            "model.hidden_dim=32",
            "model.use_hp_attention=false",
            "flip_prob=0",
            "grad_clip=2",
        ]
    )
    assert config.epochs == 3 and isinstance(config.epochs, int)
    assert config.lr == pytest.approx(1e-3)
    assert config.data_root is None
    assert config.output == "/tmp/x"
    assert config.model == {"hidden_dim": 32, "use_hp_attention": False}
    assert config.flip_prob == 0.0 and isinstance(config.flip_prob, float)
    assert config.grad_clip == 2.0


def test_unknown_override_lists_valid_keys() -> None:
    with pytest.raises(ValueError, match="unknown key 'epoch'") as info:
        TrainConfig().with_overrides(["epoch=3"])
    assert "epochs" in str(info.value) and "weight_decay" in str(info.value)


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("epochs=2.5", "expected an integer"),
        ("lr=fast", "expected a number"),
        ("seed", "expected key=value"),
        ("amp=fp8", "amp: expected one of"),
        ("epochs=0", "epochs: expected an integer >= 1"),
    ],
)
def test_bad_override_values(item: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TrainConfig().with_overrides([item])


def test_yaml_unknown_key_and_wrong_type(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("epochs: 2\nlearning_rate: 0.1\n")
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['learning_rate'\]") as info:
        TrainConfig.from_yaml(bad)
    assert "lr" in str(info.value)
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("epochs: many\n")
    with pytest.raises(ValueError, match="epochs: expected int"):
        TrainConfig.from_yaml(wrong)


def test_round_trip_and_shipped_configs() -> None:
    config = TrainConfig(epochs=5, model={"dropout": 0.0})
    assert TrainConfig.from_dict(config.to_dict()) == config
    paper = TrainConfig.from_yaml(REPO / "configs" / "interaction.yaml")
    assert (paper.epochs, paper.lr, paper.weight_decay) == (64, 3e-4, 1e-4)
    assert (paper.flip_prob, paper.lane_occlusion) == (0.5, 0.2)
    quick = TrainConfig.from_yaml(REPO / "configs" / "quickstart.yaml")
    assert quick.data_source == "quickstart"
    cpu = TrainConfig.from_yaml(REPO / "configs" / "interaction_cpu.yaml")
    assert cpu.model == {"trajectory_prior": "constant_velocity_modes"}
    assert cpu.objective().score_target == "refined"
    assert (
        HPNetConfig.from_dict(
            {**HPNetConfig.from_yaml(REPO / cpu.model_config).to_dict(), **cpu.model}
        ).trajectory_prior
        == "constant_velocity_modes"
    )
