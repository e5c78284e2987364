"""Scene forecasters as ``tensordict.nn`` modules: a scene batch in, the joint forecast made at
its last history step out.

In keys: scene-batch keys of :mod:`prediction.batch` (``in_keys`` of each forecaster lists the
ones it reads; the predictor sees only those). Out keys (the defaults, :data:`OUT_KEYS`;
``out_keys=`` names others, in this order):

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

import functools
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from envs.scene import Scene
from hpnet_marl.checkpoint import default_checkpoint_name, load_hpnet, shipped_checkpoint
from hpnet_marl.streams import (
    ConstantVelocityStream,
    ForecastStream,
    HPNetStream,
    HPNetStreamGroup,
    JointForecast,
    LoopedStreamGroup,
    StreamGroup,
)
from prediction import HPNet
from prediction.baselines import CV_MODES, constant_velocity
from prediction.batch import FUTURE_STEPS, HISTORY_STEPS
from prediction.data import collate_scenes, scene_to_sample
from prediction.streaming import StreamingHPNet

OUT_KEYS: tuple[NestedKey, NestedKey] = (("forecast", "trajectory"), ("forecast", "probs"))
"""The keys a forecaster writes by default (see the module docstring)."""

PredictFn = Callable[[TensorDictBase], TensorDictBase]
"""A batch predictor: scene batch ``[B]`` -> ``"trajectory" [B, T, K, N, F, 2]``,
``"logits" [B, T, K]`` (the output keys of :class:`prediction.HPNet`)."""


class SceneForecaster(TensorDictModuleBase):
    """A batch predictor as a TensorDict module: reads ``in_keys`` of a scene batch, writes the
    forecast made at its last frame under ``out_keys`` (trajectory ``[B, K, N, F, 2]`` metres,
    scene frame; mode probabilities ``[B, K]``).

    Args:
        predict: the batch predictor (see :data:`PredictFn`); it is given the batch's
            ``in_keys`` entries only.
        in_keys: the scene-batch keys it reads.
        num_modes: ``K``.
        model: the ``nn.Module`` holding its weights, if any (registered, so ``.to()``,
            ``.eval()`` and ``parameters()`` see them).
        out_keys: the trajectory key and the probabilities key; default :data:`OUT_KEYS`.
        window: the frames a window stream feeds it (:meth:`stream` with ``streaming=False``).

    Examples:
        >>> import numpy as np
        >>> from hpnet_marl import ConstantVelocityForecaster
        >>> from prediction.synthetic import random_batch
        >>> rng = np.random.default_rng(0)
        >>> batch = random_batch(rng, batch_size=2, num_agents=5, num_frames=10)  # history only
        >>> forecaster = ConstantVelocityForecaster(out_keys=["cv_trajectory", "cv_probs"])
        >>> forecaster.in_keys
        [('agent', 'position'), ('agent', 'velocity')]
        >>> out = forecaster(batch)
        >>> out is batch, out["cv_trajectory"].shape, out["cv_probs"].shape
        (True, torch.Size([2, 6, 5, 30, 2]), torch.Size([2, 6]))
    """

    def __init__(
        self,
        predict: PredictFn,
        in_keys: Sequence[NestedKey],
        num_modes: int,
        model: nn.Module | None = None,
        out_keys: Sequence[NestedKey] = OUT_KEYS,
        window: int = HISTORY_STEPS,
    ) -> None:
        super().__init__()
        if len(out_keys) != 2:
            raise ValueError(
                f"{type(self).__name__} out_keys: expected two keys (trajectory, probs), "
                f"got {list(out_keys)}"
            )
        self.in_keys = list(in_keys)
        self.out_keys = list(out_keys)
        self.predict = predict
        self.model = model
        self.num_modes = num_modes
        self.horizon = FUTURE_STEPS
        self.window = window

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the forecast made at the batch's last frame into ``tensordict`` (in place).

        Args:
            tensordict: a scene batch ``[B]`` (:mod:`prediction.batch`) with ``in_keys``.

        Returns:
            ``tensordict`` with ``out_keys``: trajectory ``[B, K, N, F, 2]`` (scene frame,
            metres) and probabilities ``[B, K]`` (softmax of the last step's logits).
        """
        out = self.predict(tensordict.select(*self.in_keys))
        trajectory_key, probs_key = self.out_keys_source
        tensordict.set(trajectory_key, out["trajectory"][:, -1])
        tensordict.set(probs_key, torch.softmax(out["logits"][:, -1].float(), dim=-1))
        return tensordict

    def stream(self, streaming: bool = True) -> ForecastStream:
        """A per-environment stream (:mod:`hpnet_marl.streams`).

        A plain batch predictor caches nothing between frames, so it only offers the window
        stream (``streaming=False``: the last ``window`` frames forecast afresh at every step);
        subclasses with a streaming form override this.

        Raises:
            ValueError: ``streaming`` is True.
        """
        if streaming:
            raise ValueError(
                f"{type(self).__name__} has no streaming form (nothing cached between frames): "
                "ask for stream(streaming=False), e.g. ForecastObservation(..., streaming=False)"
            )
        return WindowStream(self, num_frames=self.window)

    @torch.no_grad()
    def forecast_scene(self, scene: Scene) -> JointForecast:
        """The joint forecast made at the scene's last frame from all its frames, map frame."""
        batch = collate_scenes([scene_to_sample(scene, with_future=False)])
        out = self.forward(batch)  # not self(): select_out_keys' hook would drop an output
        trajectory_key, probs_key = self.out_keys_source
        origin = batch["origin"][0].numpy()
        trajectory = out[trajectory_key][0].double().numpy() + origin
        return JointForecast(
            track_ids=tuple(scene.agents.track_ids),
            trajectory=trajectory.astype(np.float32),
            probs=out[probs_key][0].numpy().astype(np.float32),
            valid=scene.agents.valid[:, -1].copy(),
        )


class WindowStream:
    """A stream that forecasts ``current_scene(num_frames)`` from scratch at every frame.

    Args:
        forecaster: the scene forecaster.
        num_frames: the frames fed at every step (the model's 10 history steps for HPNet).
    """

    def __init__(self, forecaster: SceneForecaster, num_frames: int = HISTORY_STEPS) -> None:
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


def _constant_velocity_at_last_frame(batch: TensorDictBase, num_modes: int) -> TensorDict:
    """:func:`prediction.baselines.constant_velocity` of the batch's last frame only."""
    return constant_velocity(_last_frame(batch), num_modes=num_modes)


class ConstantVelocityForecaster(SceneForecaster):
    """:func:`prediction.baselines.constant_velocity` as a forecaster (no weights).

    In keys: ``("agent", "position")``, ``("agent", "velocity")``. Mode ``k`` follows
    ``CV_MODES[k]`` (mode 0 keeps the current velocity); the probabilities are the modes' priors.

    Args:
        num_modes: ``K`` (at most ``len(CV_MODES)`` = 6).
        out_keys: see :class:`SceneForecaster`.
    """

    def __init__(self, num_modes: int = 6, out_keys: Sequence[NestedKey] = OUT_KEYS) -> None:
        if not 1 <= num_modes <= len(CV_MODES):
            raise ValueError(f"num_modes: expected 1 .. {len(CV_MODES)}, got {num_modes}")
        super().__init__(
            functools.partial(_constant_velocity_at_last_frame, num_modes=num_modes),
            in_keys=[("agent", "position"), ("agent", "velocity")],
            num_modes=num_modes,
            out_keys=out_keys,
            window=1,
        )

    def stream(self, streaming: bool = True) -> ForecastStream:
        """The stateless streaming equivalent (:class:`ConstantVelocityStream`) when
        ``streaming``, else a :class:`WindowStream` of the newest frame through the module."""
        if streaming:
            return ConstantVelocityStream(self.num_modes, self.horizon)
        return super().stream(streaming=False)


HPNET_IN_KEYS: tuple[NestedKey, ...] = (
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


def hpnet_in_keys(model: HPNet) -> tuple[NestedKey, ...]:
    """The scene-batch keys ``model`` reads: :data:`HPNET_IN_KEYS`, plus the lanes' bound
    polylines when its config has ``lane_boundaries``."""
    if model.config.lane_boundaries:
        return (*HPNET_IN_KEYS, ("lane", "left_bound"), ("lane", "right_bound"))
    return HPNET_IN_KEYS


def _last_frame(batch: TensorDictBase) -> TensorDictBase:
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
        out_keys: see :class:`SceneForecaster`.
    """

    model: HPNet

    def __init__(self, model: HPNet, out_keys: Sequence[NestedKey] = OUT_KEYS) -> None:
        if model.config.output_mode != "joint":
            raise ValueError(
                f"HPNetForecaster needs a joint-mode HPNet, got output_mode="
                f"{model.config.output_mode!r}"
            )
        model.eval()
        super().__init__(
            model.__call__,  # a bound method: the model is registered once, as ``model``
            in_keys=hpnet_in_keys(model),
            num_modes=model.config.num_modes,
            model=model,
            out_keys=out_keys,
            window=model.config.history_steps,
        )
        self.horizon = model.config.future_steps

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
        return super().stream(streaming=False)

    def stream_group(self, count: int, streaming: bool = True) -> StreamGroup:
        """The streams of ``count`` environments (:func:`hpnet_marl.streams.make_stream_group`):
        with ``streaming``, an :class:`HPNetStreamGroup` (one model call per frame for all the
        environments' scenes), else the window streams of :meth:`stream` one after another.

        Raises:
            ValueError: ``count`` < 1.
        """
        if streaming:
            return HPNetStreamGroup(self.model, count)
        if count < 1:
            raise ValueError(f"HPNetForecaster.stream_group: count must be >= 1, got {count}")
        return LoopedStreamGroup([self.stream(streaming=False) for _ in range(count)])
