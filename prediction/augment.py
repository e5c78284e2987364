"""Training augmentations of scene-batch samples (:mod:`prediction.batch`): the paper's
horizontal flip and lane occlusion, and :class:`TrainAugment` that draws them for a Dataset.

Both functions return a new TensorDict and leave their input untouched. They transform the keys
of :mod:`prediction.batch` and work on one sample (``batch_size=[]``) or on a batch
(``batch_size=[B]``).
"""

from __future__ import annotations

import hashlib

import torch
from tensordict import TensorDict
from torch.utils.data import get_worker_info

from prediction.batch import RELATION_LEFT, RELATION_RIGHT


def horizontal_flip(sample: TensorDict) -> TensorDict:
    """Mirror a scene about the scene frame's x axis (``y -> -y``).

    Positions, velocities, targets, lane midpoints and lane points get ``y -> -y``; agent and
    lane headings ``theta -> -theta`` (so every relative angle between two directions is
    negated too, ``theta -> -theta``, never ``pi - theta``); the left and right neighbour
    relations swap, and so do the left and right bound polylines (mirrored, the left bound
    lies on the right of the driving direction). ``origin`` is kept: ``position + origin`` is
    the scene mirrored about the horizontal line through ``origin``. Flipping twice gives the
    sample back exactly.
    """
    out = sample.clone()
    agent, lane = out["agent"], out["lane"]
    for key in (
        ("position", "velocity", "target") if "target" in agent else ("position", "velocity")
    ):
        agent[key][..., 1].neg_()
    agent["heading"].neg_()
    for key in ("position", "points", "left_bound", "right_bound"):
        if key in lane:
            lane[key][..., 1].neg_()
    lane["heading"].neg_()
    if "left_bound" in lane:
        lane["left_bound"], lane["right_bound"] = lane["right_bound"], lane["left_bound"]
    relation = lane["relation"]
    left, right = relation == RELATION_LEFT, relation == RELATION_RIGHT
    relation[left] = RELATION_RIGHT
    relation[right] = RELATION_LEFT
    return out


def _occlude_one(lane: TensorDict, ratio: float, generator: torch.Generator | None) -> None:
    """In place on one scene's ``lane`` sub-TensorDict (batch ``[M]``)."""
    real = lane["mask"].nonzero().flatten()
    count = int(ratio * len(real) + 0.5)
    if count == 0:
        return
    drop = real[torch.randperm(len(real), generator=generator)[:count]]
    lane["mask"][drop] = False
    lane["relation"][drop, :] = 0
    lane["relation"][:, drop] = 0


def lane_occlusion(
    sample: TensorDict, ratio: float, generator: torch.Generator | None = None
) -> TensorDict:
    """Drop ``round(ratio * M_real)`` of a scene's real lanes, chosen uniformly at random.

    A dropped lane gets ``mask`` False and every relation to or from it set to 0 (none); its
    other tensors keep their values. In a batch each scene drops its own share of its lanes.

    Args:
        sample: a sample (``batch_size=[]``) or a batch (``batch_size=[B]``).
        ratio: fraction of lanes to drop, in ``[0, 1]``.
        generator: the random source (torch's global one when None).

    Raises:
        ValueError: ``ratio`` outside ``[0, 1]`` or a sample with more than one batch dim.
    """
    if not 0.0 <= ratio <= 1.0:
        raise ValueError(f"lane_occlusion: ratio must be in [0, 1], got {ratio}")
    if sample.batch_dims > 1:
        raise ValueError(f"lane_occlusion: expected batch_size [] or [B], got {sample.batch_size}")
    out = sample.clone()
    lanes = [out["lane"]] if sample.batch_dims == 0 else [out["lane"][b] for b in range(len(out))]
    for lane in lanes:
        _occlude_one(lane, ratio, generator)
    return out


class TrainAugment:
    """The paper's training augmentation, as a :class:`prediction.dataset.SceneDataset` transform.

    Each call flips the sample horizontally with probability ``flip_prob``, then drops
    ``lane_occlusion`` of its lanes (:func:`lane_occlusion`).

    Randomness: a ``torch.Generator`` seeded from ``seed`` in the main process; inside a
    DataLoader worker, seeded from ``seed`` and the worker's own seed (which torch derives anew
    for every epoch from the main process's RNG), so workers and epochs draw differently and a
    run with ``torch.manual_seed`` is reproducible.

    Args:
        flip_prob: probability of a horizontal flip, in ``[0, 1]``.
        lane_occlusion: fraction of lanes dropped from every sample, in ``[0, 1]``.
        seed: base seed.
    """

    def __init__(self, flip_prob: float = 0.5, lane_occlusion: float = 0.2, seed: int = 0) -> None:
        if not (0.0 <= flip_prob <= 1.0 and 0.0 <= lane_occlusion <= 1.0):
            raise ValueError(
                f"TrainAugment: flip_prob and lane_occlusion must be in [0, 1], "
                f"got {flip_prob}, {lane_occlusion}"
            )
        self.flip_prob = flip_prob
        self.lane_occlusion = lane_occlusion
        self.seed = seed
        self._generator: torch.Generator | None = None
        self._worker_seed: int | None = None

    def _rng(self) -> torch.Generator:
        info = get_worker_info()
        worker_seed = None if info is None else info.seed
        if self._generator is None or worker_seed != self._worker_seed:
            digest = hashlib.blake2b(f"{self.seed}/{worker_seed}".encode(), digest_size=8)
            self._generator = torch.Generator().manual_seed(
                int.from_bytes(digest.digest(), "little")
            )
            self._worker_seed = worker_seed
        return self._generator

    def __call__(self, sample: TensorDict) -> TensorDict:
        rng = self._rng()
        if torch.rand((), generator=rng).item() < self.flip_prob:
            sample = horizontal_flip(sample)
        if self.lane_occlusion > 0:
            sample = lane_occlusion(sample, self.lane_occlusion, rng)
        return sample

    def __repr__(self) -> str:
        return (
            f"TrainAugment(flip_prob={self.flip_prob}, lane_occlusion={self.lane_occlusion}, "
            f"seed={self.seed})"
        )
