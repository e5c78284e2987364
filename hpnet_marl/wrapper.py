"""``ForecastWrapper``: joint forecasts in the observations of a plain PettingZoo env.

A parallel env in, a parallel env out. Every agent's observation becomes a ``gymnasium`` ``Dict``:

===================== ======================================== ==============================
key                   space                                    meaning
===================== ======================================== ==============================
``"observation"``     the wrapped env's observation space      the original observation
``"forecast"``        ``Box(-inf, inf, (K, M, F, 2), float32)`` the ``M`` nearest other
                                                               vehicles' joint futures in the
                                                               agent's frame (x ahead, y left,
                                                               metres), modes most probable
                                                               first, empty slots zero
``"forecast_mask"``   ``MultiBinary(M)`` (int8)                slot ``m`` is a real vehicle
``"forecast_probs"``  ``Box(0, 1, (K,), float32)``             scene mode probabilities
===================== ======================================== ==============================

The wrapped env must offer the scene API of :mod:`envs` environments (``current_scene``,
``agent_track_id`` on ``unwrapped``; see :mod:`hpnet_marl.provider`). One forecast stream per
wrapper: its cache is cleared on ``reset`` and fed one frame per ``step``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from hpnet_marl.observation import ForecastFeatures
from hpnet_marl.provider import ForecastProvider, scene_env


class ForecastWrapper(BaseParallelWrapper):
    """Adds the forecast keys (module docstring) to every agent's observation.

    Args:
        env: a PettingZoo ``ParallelEnv`` of :mod:`envs` (or one with the same scene API).
        forecaster: an :mod:`hpnet_marl.forecaster` forecaster.
        num_neighbors: ``M``.
        streaming: feed the forecaster one frame per step (True) or recompute its window.
    """

    def __init__(
        self,
        env: ParallelEnv,
        forecaster: Any,
        num_neighbors: int = 4,
        streaming: bool = True,
    ) -> None:
        super().__init__(env)
        scene_env(env)  # fail at construction, not at the first reset
        self.provider = ForecastProvider(forecaster.stream(streaming), num_neighbors)
        k, m, f = self.provider.num_modes, num_neighbors, self.provider.horizon
        self._spaces = {
            "forecast": gymnasium.spaces.Box(-np.inf, np.inf, (k, m, f, 2), np.float32),
            "forecast_mask": gymnasium.spaces.MultiBinary(m),
            "forecast_probs": gymnasium.spaces.Box(0.0, 1.0, (k,), np.float32),
        }
        self._observation_spaces: dict[str, gymnasium.spaces.Dict] = {}

    def observation_space(self, agent: str) -> gymnasium.spaces.Dict:
        if agent not in self._observation_spaces:
            self._observation_spaces[agent] = gymnasium.spaces.Dict(
                {"observation": self.env.observation_space(agent), **self._spaces}
            )
        return self._observation_spaces[agent]

    def _extend(self, observations: dict[str, Any], *, reset: bool) -> dict[str, dict[str, Any]]:
        agents = list(observations)
        features: ForecastFeatures = self.provider.observe(self.env, agents, reset=reset)
        return {
            agent: {
                "observation": observations[agent],
                "forecast": features.forecast[i],
                "forecast_mask": features.mask[i].astype(np.int8),
                "forecast_probs": features.probs[i],
            }
            for i, agent in enumerate(agents)
        }

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
        observations, infos = self.env.reset(seed=seed, options=options)
        return self._extend(observations, reset=True), infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """The wrapped env's step with forecasts added; a step once no agent is live (see
        :mod:`envs.sim.ended`) passes through without feeding the forecast stream."""
        if not self.env.agents:
            return self.env.step(actions)
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        return self._extend(observations, reset=False), rewards, terminations, truncations, infos
