"""HPNet in plain PyTorch: scene tensors and batching, the model, losses, metrics, baselines and
the streaming state. Reads scenes from :mod:`envs`."""

from prediction.config import HPNetConfig
from prediction.losses import joint_loss, marginal_loss
from prediction.model import HPNet
from prediction.streaming import StreamFrame, StreamingHPNet, StreamOutput

__all__ = [
    "HPNet",
    "HPNetConfig",
    "StreamFrame",
    "StreamOutput",
    "StreamingHPNet",
    "joint_loss",
    "marginal_loss",
]
