"""Map frame ↔ agent frame.

An agent's frame has its origin at the agent's position, its x axis along the agent's heading
and its y axis to the agent's left (counter-clockwise), in metres. Works on numpy arrays and on
torch tensors alike.

Shapes: ``origin`` is ``[*S, 2]`` and ``heading`` ``[*S]`` (one pose per leading index);
``points`` is ``[*S, *P, 2]``: every point under leading index ``s`` is taken to the frame of
pose ``s``. ``S`` may be empty (one pose for all points).
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

Array = TypeVar("Array", np.ndarray, torch.Tensor)


def _pose_views(points: Array, origin: Array, heading: Array) -> tuple[Array, Array, Array]:
    """``origin`` as ``[*S, 1.., 2]``, cos and sin of ``heading`` as ``[*S, 1..]``."""
    if origin.shape[-1] != 2:
        raise ValueError(f"origin must end in a dimension of 2 (x, y), got shape {origin.shape}")
    if tuple(heading.shape) != tuple(origin.shape[:-1]):
        raise ValueError(
            f"heading shape {tuple(heading.shape)} must be origin's leading shape "
            f"{tuple(origin.shape[:-1])}"
        )
    extra = points.ndim - origin.ndim
    if extra < 0 or tuple(points.shape[: heading.ndim]) != tuple(heading.shape):
        raise ValueError(
            f"points shape {tuple(points.shape)} must start with the poses' shape "
            f"{tuple(heading.shape)} and end in 2"
        )
    pose_shape = tuple(heading.shape) + (1,) * extra
    if isinstance(points, torch.Tensor):
        cos, sin = torch.cos(heading), torch.sin(heading)
    else:
        cos, sin = np.cos(heading), np.sin(heading)
    return origin.reshape(*pose_shape, 2), cos.reshape(pose_shape), sin.reshape(pose_shape)


def to_agent_frame(points: Array, origin: Array, heading: Array) -> Array:
    """Map-frame points ``[*S, *P, 2]`` (metres) into the frames of the poses ``origin [*S, 2]``,
    ``heading [*S]`` (radians); returns ``[*S, *P, 2]`` metres."""
    origin_v, cos, sin = _pose_views(points, origin, heading)
    dx = points[..., 0] - origin_v[..., 0]
    dy = points[..., 1] - origin_v[..., 1]
    x = cos * dx + sin * dy
    y = -sin * dx + cos * dy
    if isinstance(points, torch.Tensor):
        return torch.stack((x, y), dim=-1)
    return np.stack((x, y), axis=-1)


def to_map_frame(points: Array, origin: Array, heading: Array) -> Array:
    """Inverse of :func:`to_agent_frame`: agent-frame points ``[*S, *P, 2]`` back to the map."""
    origin_v, cos, sin = _pose_views(points, origin, heading)
    x = cos * points[..., 0] - sin * points[..., 1] + origin_v[..., 0]
    y = sin * points[..., 0] + cos * points[..., 1] + origin_v[..., 1]
    if isinstance(points, torch.Tensor):
        return torch.stack((x, y), dim=-1)
    return np.stack((x, y), axis=-1)
