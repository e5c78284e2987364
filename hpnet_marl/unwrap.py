"""The PettingZoo environment inside a torchrl environment.

torchrl's ``PettingZooWrapper`` keeps the environment it wraps in its ``_env`` attribute and has
no public accessor for it (torchrl 0.15; its ``_EnvWrapper`` docstring names ``env._env`` as the
way in). :func:`pettingzoo_env` is the one place in this project that reads it; a test pins the
behaviour, so a torchrl release that moves it fails there.
"""

from __future__ import annotations

from typing import Any

from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper


def pettingzoo_env(env: EnvBase) -> Any:
    """The PettingZoo environment that ``env`` wraps, as it was given to the wrapper (still in
    its PettingZoo wrappers: ``.unwrapped`` is the simulator).

    Args:
        env: a ``PettingZooWrapper`` (or subclass, e.g. :class:`hpnet_marl.FastPettingZooWrapper`),
            or a ``TransformedEnv`` around one (any depth), as :func:`hpnet_marl.make_env` makes.

    Raises:
        TypeError: ``env`` holds no single PettingZoo environment (e.g. a batched
            ``ParallelEnv``, whose sub-environments live in worker processes).
    """
    base = env
    while isinstance(base, TransformedEnv):
        base = base.base_env
    if not isinstance(base, PettingZooWrapper):
        raise TypeError(
            f"pettingzoo_env: expected a PettingZooWrapper or a TransformedEnv around one, got "
            f"{type(env).__name__}"
            + ("" if base is env else f" around {type(base).__name__}")
            + "; a batched env holds one PettingZoo env per worker: reach them inside the workers"
        )
    return base._env
