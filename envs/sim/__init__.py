"""The multi-agent driving simulator behind the PettingZoo environments (numpy only).

Modules, each with one job: :mod:`~envs.sim.kinematics` (bicycle model and its inverse),
:mod:`~envs.sim.idm` (car-following), :mod:`~envs.sim.paths` (dense route polylines),
:mod:`~envs.sim.conflicts` (conflict zones and giving way), :mod:`~envs.sim.collision`
(oriented boxes), :mod:`~envs.sim.drivable` (drivable-area raster), :mod:`~envs.sim.world`
(the vectorised state and step), :mod:`~envs.sim.observation`, :mod:`~envs.sim.reward`,
:mod:`~envs.sim.history` (ring buffer and Scene), :mod:`~envs.sim.traffic` (route traffic on
procedural maps), :mod:`~envs.sim.replay` (logged traffic of INTERACTION recordings),
:mod:`~envs.sim.env` (the PettingZoo ParallelEnv), :mod:`~envs.sim.procedural_env` (the
procedural environments' config), and :mod:`~envs.sim.reference` (plain reference computations
the fast paths are tested against).

The simulator imports, of :mod:`envs`, only itself, the contracts (``envs.scene``,
``envs.lanegraph``, ``envs.errors``) and ``envs.angles``: maps, recordings and the renderer are
handed to it by the modules above (:mod:`envs.builders`, :mod:`envs.recordings`,
:mod:`envs.drawing`).
"""

from envs.sim.env import DrivingEnv, EnvConfig
from envs.sim.observation import ObservationLayout
from envs.sim.reward import RewardWeights
from envs.sim.world import Kind, World, WorldConfig

__all__ = [
    "DrivingEnv",
    "EnvConfig",
    "Kind",
    "ObservationLayout",
    "RewardWeights",
    "World",
    "WorldConfig",
]
