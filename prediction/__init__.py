"""HPNet in plain PyTorch: scene tensors and batching, the model, losses, metrics, baselines and
the streaming state. Reads scenes from :mod:`envs`."""

from prediction.config import HPNetConfig
from prediction.model import HPNet

__all__ = ["HPNet", "HPNetConfig"]
