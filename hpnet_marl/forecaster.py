"""Scene forecasters as ``tensordict.nn.TensorDictModule``: a scene batch in, the joint forecast
made at its last history step out.

In keys: scene-batch keys of :mod:`prediction.batch` (``in_keys`` of each forecaster lists the
ones it reads). Out keys:

========================== ==================== ==========================================
key                        shape                meaning
========================== ==================== ==========================================
``("forecast", "trajectory")`` ``[B, K, N, F, 2]`` metres, **scene frame** (add ``origin``
                                                for map metres): mode ``k``'s positions of
                                                agent ``n`` at the ``F`` frames after the
                                                last history step
``("forecast", "probs")``  ``[B, K]``           scene-level mode probabilities (softmax of
                                                the model's logits at that step)
========================== ==================== ==========================================

The forecast is the one made at the batch's last frame ``T_all - 1``: give history-only
batches (cut a training batch to its history frames first; ``agent.target`` is never read).
Each forecaster also makes the per-environment :mod:`hpnet_marl.streams` that the transform and the
wrapper use (:meth:`SceneForecaster.stream`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import Tensor, nn

from envs.scene import Scene
from hpnet_marl.checkpoint import default_checkpoint_name, load_hpnet, shipped_checkpoint
from hpnet_marl.streams import (
    ConstantVelocityStream,
    ForecastStream,
    HPNetStream,
    JointForecast,
)
from prediction import HPNet
from prediction.baselines import CV_MODES, constant_velocity
from prediction.batch import FUTURE_STEPS
from prediction.data import collate_scenes, scene_to_sample
from prediction.streaming import StreamingHPNet

Key = str | tuple[str, ...]

OUT_KEYS: tuple[Key, Key] = (("forecast", "trajectory"), ("forecast", "probs"))
"""The keys every forecaster writes (see the module docstring)."""

PredictFn = Callable[[TensorDict], TensorDict]
"""A batch predictor: scene batch ``[B]`` -> ``"trajectory" [B, T, K, N, F, 2]``,
``"logits" [B, T, K]`` (the output keys of :class:`prediction.HPNet`)."""


class _LastStep(nn.Module):
    """Rebuilds a scene batch from ``in_keys`` tensors, predicts, keeps the last step."""

    def __init__(self, predict: PredictFn, in_keys: Sequence[Key], model: nn.Module | None):
        super().__init__()
        self.predict = predict
        self.keys = list(in_keys)
        self.model = model  # registered so .to(), .eval(), parameters() see the weights

    def forward(self, *tensors: Tensor) -> tuple[Tensor, Tensor]:
        batch = _rebuild_batch(self.keys, tensors)
        out = self.predict(batch)
        trajectory = out["trajectory"][:, -1]  # [B, K, N, F, 2]
        probs = torch.softmax(out["logits"][:, -1].float(), dim=-1)  # [B, K]
        return trajectory, probs


def _rebuild_batch(keys: Sequence[Key], tensors: Sequence[Tensor]) -> TensorDict:
    """A scene batch with the given entries; ``agent`` ``[B, N]`` and ``lane`` ``[B, M]``."""
    groups: dict[str, dict[str, Tensor]] = {}
    top: dict[str, Tensor] = {}
    for key, tensor in zip(keys, tensors, strict=True):
        if isinstance(key, tuple) and len(key) == 2:
            groups.setdefault(key[0], {})[key[1]] = tensor
        else:
            top[key if isinstance(key, str) else key[0]] = tensor
    batch = TensorDict(top, batch_size=[tensors[0].shape[0]])
    for name, entries in groups.items():
        first = next(iter(entries.values()))
        batch[name] = TensorDict(entries, batch_size=first.shape[:2])
    return batch


class SceneForecaster(TensorDictModule):
    """A batch predictor as a TensorDictModule writing :data:`OUT_KEYS` at the last step.

    Args:
        predict: the batch predictor (see :data:`PredictFn`).
        in_keys: the scene-batch keys it reads.
        num_modes: ``K``.
        model: the ``nn.Module`` holding its weights, if any.
    """

    def __init__(
        self,
        predict: PredictFn,
        in_keys: Sequence[Key],
        num_modes: int,
        model: nn.Module | None = None,
    ) -> None:
        super().__init__(
            _LastStep(predict, in_keys, model), in_keys=list(in_keys), out_keys=list(OUT_KEYS)
        )
        self.num_modes = num_modes
        self.horizon = FUTURE_STEPS

    def stream(self, streaming: bool = True) -> ForecastStream:
        """A per-environment stream that recomputes the whole window at every frame."""
        return WindowStream(self)

    @torch.no_grad()
    def forecast_scene(self, scene: Scene) -> JointForecast:
        """The joint forecast made at the scene's last frame from all its frames, map frame."""
        batch = collate_scenes([scene_to_sample(scene, with_future=False)])
        out = self(batch)
        origin = batch["origin"][0].numpy()
        trajectory = out["forecast", "trajectory"][0].double().numpy() + origin
        return JointForecast(
            track_ids=tuple(scene.agents.track_ids),
            trajectory=trajectory.astype(np.float32),
            probs=out["forecast", "probs"][0].numpy().astype(np.float32),
            valid=scene.agents.valid[:, -1].copy(),
        )


class WindowStream:
    """A stream that forecasts ``current_scene(num_frames)`` from scratch at every frame.

    Args:
        forecaster: the scene forecaster.
        num_frames: the frames fed at every step (the model's 10 history steps for HPNet).
    """

    def __init__(self, forecaster: SceneForecaster, num_frames: int = 10) -> None:
        self.forecaster = forecaster
        self.num_frames = num_frames
        self.num_modes = forecaster.num_modes
        self.horizon = forecaster.horizon

    def reset(self) -> None:
        """Nothing cached: the window is re-read from the environment at every step."""

    def step(self, scene: Scene) -> JointForecast:
        return self.forecaster.forecast_scene(scene)

    def cache_len(self) -> int:
        return 0


class ConstantVelocityForecaster(SceneForecaster):
    """:func:`prediction.baselines.constant_velocity` as a forecaster (no weights).

    In keys: ``("agent", "position")``, ``("agent", "velocity")``. Mode ``k`` follows
    ``CV_MODES[k]`` (mode 0 keeps the current velocity); the probabilities are the modes' priors.

    Args:
        num_modes: ``K`` (at most ``len(CV_MODES)`` = 6).
    """

    def __init__(self, num_modes: int = 6) -> None:
        if not 1 <= num_modes <= len(CV_MODES):
            raise ValueError(f"num_modes: expected 1 .. {len(CV_MODES)}, got {num_modes}")
        super().__init__(
            lambda batch: constant_velocity(_last_frame(batch), num_modes=num_modes),
            in_keys=[("agent", "position"), ("agent", "velocity")],
            num_modes=num_modes,
        )

    def stream(self, streaming: bool = True) -> ForecastStream:
        """The stateless streaming equivalent (:class:`ConstantVelocityStream`) when
        ``streaming``, else a :class:`WindowStream` through the batch module."""
        if streaming:
            return ConstantVelocityStream(self.num_modes, self.horizon)
        return WindowStream(self, num_frames=1)


HPNET_IN_KEYS: tuple[Key, ...] = (
    ("agent", "position"),
    ("agent", "velocity"),
    ("agent", "heading"),
    ("agent", "valid"),
    ("agent", "mask"),
    ("agent", "length"),
    ("agent", "width"),
    ("agent", "type"),
    ("lane", "position"),
    ("lane", "heading"),
    ("lane", "length"),
    ("lane", "type"),
    ("lane", "points"),
    ("lane", "mask"),
    ("lane", "relation"),
)
"""The scene-batch keys :class:`prediction.HPNet` reads (with its default map encoder; see
:func:`hpnet_in_keys`)."""


def hpnet_in_keys(model: HPNet) -> tuple[Key, ...]:
    """The scene-batch keys ``model`` reads: :data:`HPNET_IN_KEYS`, plus the lanes' bound
    polylines when its config has ``lane_boundaries``."""
    if model.config.lane_boundaries:
        return (*HPNET_IN_KEYS, ("lane", "left_bound"), ("lane", "right_bound"))
    return HPNET_IN_KEYS


def _last_frame(batch: TensorDict) -> TensorDict:
    """The batch's agents at its last frame only (``T_all = 1``)."""
    out = batch.clone(recurse=False)
    agent = batch["agent"]
    out["agent"] = agent.apply(lambda x: x[:, :, -1:], batch_size=agent.batch_size)
    return out


class HPNetForecaster(SceneForecaster):
    """:class:`prediction.HPNet` (joint mode) as a forecaster.

    In keys: :func:`hpnet_in_keys` of the model. Runs the model with every frame of the batch as a
    prediction step (its batched forward) and keeps the forecast made at the last one.

    Args:
        model: a joint-mode HPNet; put in eval mode.
    """

    def __init__(self, model: HPNet) -> None:
        if model.config.output_mode != "joint":
            raise ValueError(
                f"HPNetForecaster needs a joint-mode HPNet, got output_mode="
                f"{model.config.output_mode!r}"
            )
        model.eval()
        super().__init__(
            model, in_keys=hpnet_in_keys(model), num_modes=model.config.num_modes, model=model
        )
        self.horizon = model.config.future_steps
        self.window = model.config.history_steps

    @property
    def model(self) -> HPNet:
        return self.module.model

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, map_location: str | torch.device = "cpu"
    ) -> HPNetForecaster:
        """The forecaster of a ``training/joint.py`` checkpoint (:func:`load_hpnet`)."""
        return cls(load_hpnet(path, map_location))

    @classmethod
    def pretrained(cls, name: str) -> HPNetForecaster:
        """A checkpoint shipped with the package, by name: ``"interaction"`` (real INTERACTION
        traffic) or ``"procedural"`` (the project's simulator traffic); see
        :data:`hpnet_marl.checkpoint.SHIPPED_CHECKPOINTS`."""
        return cls.from_checkpoint(shipped_checkpoint(name))

    @classmethod
    def default(cls, env_name: str | None = None) -> HPNetForecaster:
        """The shipped checkpoint for ``env_name``: the real-data one for ``interaction_v0``
        (real maps), the procedural one otherwise (and with no name)."""
        return cls.pretrained(default_checkpoint_name(env_name))

    def stream(self, streaming: bool = True) -> ForecastStream:
        """One frame of work per step with the model's cached embeddings (``streaming``), or
        the whole ``window`` recomputed at every step."""
        if streaming:
            return HPNetStream(StreamingHPNet(self.model))
        return WindowStream(self, num_frames=self.window)
