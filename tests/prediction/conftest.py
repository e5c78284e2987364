"""Fixtures of the model tests: the small configuration, a small model and synthetic batches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from prediction import HPNet, HPNetConfig
from prediction.synthetic import random_batch


@pytest.fixture(scope="session")
def model_config_dir() -> Path:
    """``configs/model`` of the checkout."""
    return Path(__file__).resolve().parents[2] / "configs" / "model"


@pytest.fixture(scope="session")
def small_config(model_config_dir: Path) -> HPNetConfig:
    """``configs/model/small.yaml`` (D = 32, 1 TFA layer)."""
    return HPNetConfig.from_yaml(model_config_dir / "small.yaml")


@pytest.fixture(scope="session")
def tiny_config() -> HPNetConfig:
    """An even smaller model for the property tests (D = 16, 1 TFA layer, no dropout)."""
    return HPNetConfig(hidden_dim=16, num_heads=2, num_tfa_layers=1, ff_multiplier=2, dropout=0.0)


@pytest.fixture()
def tiny_model(tiny_config: HPNetConfig) -> HPNet:
    """A seeded tiny model in eval mode."""
    torch.manual_seed(0)
    return HPNet(tiny_config).eval()


@pytest.fixture(scope="session")
def batch() -> TensorDict:
    """Two synthetic 40-frame scenes (targets for 10 steps) with agent padding."""
    return random_batch(np.random.default_rng(7), batch_size=2, num_agents=(4, 7))
