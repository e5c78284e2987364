"""The PettingZoo environments inside a torchrl environment.

torchrl's ``PettingZooWrapper`` keeps the environment it wraps in its ``_env`` attribute and has
no public accessor for it (torchrl 0.15; its ``_EnvWrapper`` docstring names ``env._env`` as the
way in); a ``SerialEnv`` keeps its sub-environments in ``_envs`` (made when it starts, also with
no public accessor). This module is the one place in this project that reads either; tests pin
the behaviour, so a torchrl release that moves them fails there.
"""

from __future__ import annotations

from typing import Any

from torchrl.envs import EnvBase, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper


def _strip_transforms(env: EnvBase) -> EnvBase:
    """The base env under any depth of ``TransformedEnv``."""
    while isinstance(env, TransformedEnv):
        env = env.base_env
    return env


def pettingzoo_wrapper(env: EnvBase) -> PettingZooWrapper:
    """The ``PettingZooWrapper`` of ``env``: ``env`` itself or the base of the ``TransformedEnv``
    around it (any depth).

    Raises:
        TypeError: ``env`` holds no single PettingZoo environment (e.g. a batched env).
    """
    base = _strip_transforms(env)
    if not isinstance(base, PettingZooWrapper):
        raise TypeError(
            f"pettingzoo_env: expected a PettingZooWrapper or a TransformedEnv around one, got "
            f"{type(env).__name__}"
            + ("" if base is env else f" around {type(base).__name__}")
            + "; a batched env holds one PettingZoo env per sub-env: pettingzoo_envs() gives "
            "those of a SerialEnv"
        )
    return base


def pettingzoo_env(env: EnvBase) -> Any:
    """The PettingZoo environment that ``env`` wraps, as it was given to the wrapper (still in
    its PettingZoo wrappers: ``.unwrapped`` is the simulator).

    Args:
        env: a ``PettingZooWrapper`` (or subclass, e.g. :class:`hpnet_marl.FastPettingZooWrapper`),
            or a ``TransformedEnv`` around one (any depth), as :func:`hpnet_marl.make_env` makes.

    Raises:
        TypeError: ``env`` holds no single PettingZoo environment (e.g. a batched
            ``SerialEnv``: :func:`pettingzoo_envs`).
    """
    return pettingzoo_wrapper(env)._env


def sub_envs(env: EnvBase) -> list[EnvBase]:
    """The ``B`` sub-environments of a ``SerialEnv`` (or a ``TransformedEnv`` around one, any
    depth), in batch order; the ``SerialEnv`` is started first if it is not yet.

    Raises:
        TypeError: ``env`` is no ``SerialEnv``; a ``ParallelEnv``'s sub-environments live in
            worker processes and cannot be reached from here.
    """
    base = _strip_transforms(env)
    if not isinstance(base, SerialEnv):
        where = " (its sub-envs live in worker processes)" if isinstance(base, ParallelEnv) else ""
        raise TypeError(
            f"sub_envs: expected a SerialEnv or a TransformedEnv around one, got "
            f"{type(base).__name__}{where}"
        )
    if base.is_closed:
        base.start()
    return list(base._envs)


def pettingzoo_envs(env: EnvBase) -> list[Any]:
    """The PettingZoo environment of each sub-env of a batched ``env`` (:func:`sub_envs`), or
    ``[pettingzoo_env(env)]`` for a single one.

    Raises:
        TypeError: neither (see :func:`pettingzoo_env` and :func:`sub_envs`).
    """
    if isinstance(_strip_transforms(env), PettingZooWrapper):
        return [pettingzoo_env(env)]
    return [pettingzoo_env(sub) for sub in sub_envs(env)]
