"""What :meth:`DrivingEnv.step <envs.sim.env.DrivingEnv.step>` does once no agent is live.

PettingZoo's API leaves a step with an empty ``agents`` list undefined; its own parallel
environments (every AEC environment through ``pettingzoo.utils.conversions``) answer it with
five empty dicts, and wrappers rely on that: the released SuperSuit ``black_death_v3``
(3.11.0) ends an episode only when a step reports no live agent, so after the last agent has
ended it steps the environment once more with no actions. A driving environment does the
same: nothing moves, no frame is recorded, the step counter stays, and the five dicts are
empty. The first such step of an environment warns, as it usually means a loop that should
have called ``reset()``.

What stays an error: stepping before the first ``reset()`` (``RuntimeError``) and actions for
names that are no agent of the environment (``ValueError``).
"""

from __future__ import annotations

import warnings
from typing import Any, Protocol


class _Ended(Protocol):
    """The parts of a :class:`~envs.sim.env.DrivingEnv` this module reads and writes."""

    possible_agents: list[str]
    world: Any
    warned_step_after_end: bool


STEP_AFTER_END_WARNING = (
    "step() called with no live agents (env.agents is empty: every agent has terminated or "
    "truncated); it returns empty dicts and changes nothing. Call reset() to start a new "
    "episode. (This warning is shown once per environment.)"
)


def step_after_end(env: _Ended, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
    """The step of an environment whose episode is over: ``({}, {}, {}, {}, {})``.

    Args:
        env: the environment (its ``agents`` list is empty).
        actions: ignored, except that every key must name one of ``env.possible_agents``
            (actions for agents that have ended are ignored, as in a live step).

    Raises:
        RuntimeError: the environment has never been reset.
        ValueError: an action is keyed by a name that is no possible agent.
    """
    if env.world is None:
        raise RuntimeError("step() called before reset(): call reset() first")
    unknown = sorted(set(actions) - set(env.possible_agents), key=str)
    if unknown:
        raise ValueError(
            f"actions for unknown agent(s) {unknown}; the possible agents are {env.possible_agents}"
        )
    if not env.warned_step_after_end:
        env.warned_step_after_end = True
        warnings.warn(STEP_AFTER_END_WARNING, UserWarning, stacklevel=3)
    return {}, {}, {}, {}, {}
