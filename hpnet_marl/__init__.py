"""The glue users import: HPNet forecasts as torchrl modules and transforms and as a PettingZoo
wrapper.

- :class:`HPNetForecaster`, :class:`ConstantVelocityForecaster`: TensorDict modules
  (:class:`SceneForecaster`, a ``TensorDictModuleBase``) from a scene batch to joint forecasts
  ``("forecast", "trajectory") [B, K, N, F, 2]`` and ``("forecast", "probs") [B, K]`` (keys
  configurable); ``HPNetForecaster.default()`` loads the packaged checkpoint.
- :class:`OracleForecaster`: the simulator's own future in the same layout (an upper bound).
- :class:`ForecastObservation`: torchrl transform adding every agent's neighbour forecasts;
  :class:`BatchedForecastObservation` the same for ``N`` environments in a ``SerialEnv``, one
  forecaster call a step for all of them (:class:`StreamGroup`, :func:`make_stream_group`).
- :class:`ForecastWrapper`: the same for plain PettingZoo parallel envs.
- :func:`make_env`: an :mod:`envs` environment as a torchrl env, with forecasts, in a
  :class:`FastPettingZooWrapper` (torchrl's ``PettingZooWrapper`` with a cheaper step);
  :func:`pettingzoo_env` gives the PettingZoo env inside such a torchrl env;
  :func:`make_batched_env` (``make_env(num_envs=N)``) ``N`` of them side by side.
- :mod:`hpnet_marl.policy` (MLP and set policies), :mod:`hpnet_marl.tasks` (named forecast
  settings and tasks), :mod:`hpnet_marl.render` (GIFs with forecasts).

See ``docs/marl.md``.
"""

from hpnet_marl.batched_transform import BatchedForecastObservation
from hpnet_marl.fast_wrapper import FastPettingZooWrapper
from hpnet_marl.forecaster import ConstantVelocityForecaster, HPNetForecaster, SceneForecaster
from hpnet_marl.frames import to_agent_frame, to_map_frame
from hpnet_marl.oracle import OracleForecaster
from hpnet_marl.streams import ForecastStream, JointForecast, StreamGroup, make_stream_group
from hpnet_marl.torchrl_env import make_batched_env, make_env
from hpnet_marl.transform import ForecastObservation
from hpnet_marl.unwrap import pettingzoo_env
from hpnet_marl.wrapper import ForecastWrapper

__all__ = [
    "BatchedForecastObservation",
    "ConstantVelocityForecaster",
    "FastPettingZooWrapper",
    "ForecastObservation",
    "ForecastStream",
    "ForecastWrapper",
    "HPNetForecaster",
    "JointForecast",
    "OracleForecaster",
    "SceneForecaster",
    "StreamGroup",
    "make_batched_env",
    "make_env",
    "make_stream_group",
    "pettingzoo_env",
    "to_agent_frame",
    "to_map_frame",
]
