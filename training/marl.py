"""MAPPO on ``envs.intersection_v0`` (or ``--env``) with HPNet, constant-velocity, oracle or no
forecasts in the observations (torchrl: ``Collector``, ``ClipPPOLoss``, GAE).

    python training/marl.py --forecasts hpnet --seed 0 --output runs/marl
    python training/marl.py --policy set --task crossing --forecasts oracle --output runs/x
    python training/marl.py forecasts=off seed=1 --total-frames 1200     # key=value works too
    python training/marl.py --plot runs/marl/*.csv --png runs/marl/curves.png
    python training/marl.py --summary runs/marl/*.csv --last 5
    python training/marl.py --summary runs/marl/*.csv --first 5

This file is the command line; the work lies in modules of one job each:
:mod:`training.marl_settings` (:class:`Args`, every setting, each a ``--flag`` and a
``key=value`` override through :mod:`training.cli`, documented in ``--help``; the environment and
the networks they build), :mod:`training.mappo` (the collect / learn loop and the CSV),
:mod:`training.marl_policy_file` (policy files, ``--init-from`` warm starts) and
:mod:`training.marl_reports` (``--summary``, ``--plot``).

``--forecasts``: ``off | cv | hpnet | oracle`` (:mod:`hpnet_marl.tasks`; ``oracle`` is the
simulator's own future, :mod:`hpnet_marl.oracle`). ``--policy``: ``mlp`` (the flat MLP described
below, the default) or ``set`` (neighbours as tokens, the ego attending over them,
:mod:`hpnet_marl.set_policy`). ``--task``: ``default`` (the settings below) or a preset of
:data:`hpnet_marl.tasks.TASKS` (``crossing``: gap choice at ``intersection_v0``;
``priority_crossing``: the same with traffic that does not give way to the agents), whose episode
length and reward apply unless ``--max-cycles`` / ``--reward-*`` are given.
``--base-driver true``: the policy starts as the scripted lane keeper and learns corrections to
it (:mod:`hpnet_marl.driver_base`; on the crossing task the runs from it drive, those from
random weights mostly creep, ``docs/marl.md``); with ``--driver-forecasts true`` as well, that
driver brakes for the forecasts' most probable paths instead of neighbours extrapolated at
constant velocity; ``--driver-neighbours N`` makes the plain one brake for its ``N`` nearest
observed vehicles only (a control for the forecast drivers, which brake for the
``--num-neighbors`` forecast ones); ``--driver-plan route`` makes that driver check its route
ahead at the speed it would reach instead of a line straight ahead at its current speed
(:mod:`envs.lane_keeping`); ``--driver-look-ahead M`` is how far ahead along its lane it steers
(6 m; policy files from before the flag drive 8 m ahead); ``--driver-horizon S`` how many
seconds ahead its braking looks (default: the plan's, straight 2 s, route 3 s).
``--evaluate PT ...`` drives saved
policies on fresh episodes instead of training (:mod:`training.marl_evaluate`;
``--eval-actions deterministic`` without action noise). A bad setting or
input file is one ``error:`` line (exit status 2) before anything is built. Training and
evaluating keep freed memory for reuse (:func:`prediction.allocator.keep_freed_memory`: the same
figures, less time in page faults).

All agents share one policy (decentralised: each agent's own observation) and one centralised
critic (each agent's own input followed by all agents', :class:`AgentSpecificState`), the MAPPO
recipe. The policy input is the environment's observation divided by per-field scales
(:func:`observation_scale`), plus, with ``--forecasts hpnet|cv``, the
:class:`hpnet_marl.ForecastObservation` features: the ``M`` nearest vehicles' joint forecasts in
the agent's frame, subsampled in time (every ``--forecast-stride``-th future frame), divided by
``--forecast-scale`` metres, with the neighbour mask and the mode probabilities; with
``--forecast-modes N`` only the ``N`` most probable modes' trajectories and probabilities (the
transform writes the modes most probable first; 0, the default, keeps all). Agents that are
done (collided, off the road, at the goal) are masked out by the environment and kept out of the
loss; the episode ends when all are done or truncated.

Why the defaults are what they are (measured with ``--forecasts off``, ``docs/marl.md``):
the policy's output layer starts near zero, so the first policy drives straight on instead of
steering every agent off the road; 200-step episodes, because routes are 132-146 m and agents
start at 3-8 m/s, so in 150 steps only a fast agent could reach its goal; 0.3 reward per metre of
progress instead of the environment's 0.1, because at 0.1 or 0.2 a collision (10) outweighed a
whole route's progress and the agents learned to stand still until the time ran out.

The CSV (``<output>/marl_<forecasts>_seed<seed>.csv``) has one row per collected batch, its
columns :data:`training.mappo.CSV_FIELDS`: ``iteration, frames, seconds, episodes,
episode_return, collision_rate, goal_rate, offroad_rate, speed, loss_objective, loss_critic,
loss_entropy, approx_kl, clip_fraction, explained_variance`` (:mod:`training.mappo` says what
each is).

After every batch the policy and critic are saved, atomically, to
``<output>/marl_<forecasts>_seed<seed>.pt`` (``policy``, ``critic``: ``state_dict`` s; ``args``:
the run's :class:`Args`); :func:`load_policy` rebuilds the environment and the trained policy
from it::

    policy, env, args = load_policy("runs/marl/marl_hpnet_seed0.pt")
    rollout = env.rollout(200, policy, break_when_any_done=False)

The names of those modules that tests, docs and users import from ``training.marl`` are
re-exported here (:data:`__all__`), the MLP pieces of :mod:`hpnet_marl.policy` among them (they
lived here once).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the project importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hpnet_marl.policy import (
    POLICIES,
    AgentSpecificState,
    NetworkConfig,
    PolicyInput,
    input_keys,
    observation_scale,
    shared_mlp,
)
from prediction.allocator import keep_freed_memory
from training.checkpoint import CheckpointError
from training.cli import add_field_options, given_fields, parse_overrides
from training.mappo import CSV_FIELDS, batch_stats, normalize_advantage, train
from training.marl_evaluate import EVAL_ACTIONS, evaluate_policy, evaluation_table
from training.marl_policy_file import (
    check_init_from,
    check_paths,
    load_policy,
    read_policy_file,
    save_policy,
    warm_start,
)
from training.marl_reports import (
    SUMMARY_KEYS,
    plot_runs,
    read_runs,
    short_run_notes,
    summarise,
    summary_table,
)
from training.marl_settings import GROUP, Args, build_env, build_networks, network_config

__all__ = [
    "CSV_FIELDS",
    "GROUP",
    "POLICIES",
    "SUMMARY_KEYS",
    "AgentSpecificState",
    "Args",
    "NetworkConfig",
    "PolicyInput",
    "batch_stats",
    "build_env",
    "build_networks",
    "check_init_from",
    "check_paths",
    "input_keys",
    "load_policy",
    "main",
    "network_config",
    "normalize_advantage",
    "observation_scale",
    "parse_args",
    "plot_runs",
    "read_runs",
    "save_policy",
    "shared_mlp",
    "summarise",
    "summary_table",
    "train",
    "warm_start",
]
"""What ``from training.marl import ...`` offers: this command line and the names of the modules
behind it."""


def build_parser() -> argparse.ArgumentParser:
    """Every :class:`Args` field as ``--field-name`` (help from its docstring), ``key=value``
    overrides, and the report modes."""
    parser = argparse.ArgumentParser(
        prog="training/marl.py",
        description=__doc__.split("\n\n")[0],
        epilog="Every setting is also taken as key=value (e.g. forecasts=off); a --flag wins "
        "over a key=value of the same setting. docs/marl.md has the details.",
    )
    add_field_options(parser.add_argument_group("settings of a run (Args)"), Args)
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="settings as key=value")
    reports = parser.add_argument_group("reports (instead of a run)")
    reports.add_argument("--plot", nargs="+", metavar="CSV", help="plot these runs and exit")
    reports.add_argument("--png", default="marl_curves.png", help="the --plot output")
    reports.add_argument(
        "--summary",
        nargs="+",
        metavar="CSV",
        help="print mean ± std over seeds of these runs' last batches, with a Welch t-test of "
        "each setting against off, and exit",
    )
    reports.add_argument("--last", type=int, default=5, help="batches --summary averages")
    reports.add_argument(
        "--first",
        type=int,
        metavar="N",
        help="--summary of the first N batches instead of the last",
    )
    reports.add_argument(
        "--evaluate",
        nargs="+",
        metavar="PT",
        help="drive each saved policy on fresh episodes of its task (--eval-actions) and print "
        "its outcomes (training/marl_evaluate.py), and exit",
    )
    reports.add_argument(
        "--eval-steps", type=int, default=3000, help="steps of each --evaluate environment"
    )
    reports.add_argument("--eval-envs", type=int, default=8, help="environments --evaluate drives")
    reports.add_argument(
        "--eval-seed", type=int, default=123, help="environment seed of every --evaluate policy"
    )
    reports.add_argument(
        "--eval-actions",
        choices=EVAL_ACTIONS,
        default="sample",
        help="sample: actions drawn from the policy, as in training; deterministic: the "
        "distribution's deterministic action (e.g. a --base-driver policy's driver alone)",
    )
    return parser


def parse_args(argv: Sequence[str] | None = None) -> tuple[Args, argparse.Namespace]:
    """The run's :class:`Args` (defaults, then ``key=value`` overrides, then ``--flags``) and the
    namespace (the report modes). A value that does not parse is argparse's error naming the
    flag (exit status 2).

    Raises:
        ValueError: a bad override, or settings :class:`Args` refuses.
    """
    namespace = build_parser().parse_intermixed_args(argv)
    if namespace.evaluate and (namespace.eval_steps < 1 or namespace.eval_envs < 1):
        raise ValueError(
            f"--eval-steps and --eval-envs must be >= 1, got {namespace.eval_steps} and "
            f"{namespace.eval_envs}"
        )
    if namespace.plot or namespace.summary or namespace.evaluate:
        return Args(), namespace
    values, _ = parse_overrides(namespace.overrides, Args)
    return Args(**{**values, **given_fields(namespace, Args)}), namespace


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; a bad setting or input file is one ``error:`` line and exit status 2,
    before anything is built or trained."""
    try:
        args, namespace = parse_args(argv)
        if namespace.evaluate:
            for path in namespace.evaluate:
                read_policy_file(path)  # every file is read before the first is driven
        elif not (namespace.plot or namespace.summary):
            check_paths(args)
    except (ValueError, FileNotFoundError, CheckpointError) as error:
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        print(f"training/marl.py: error: {first}", file=sys.stderr)  # one line: no traceback
        return 2
    if namespace.plot:
        plot_runs(namespace.plot, namespace.png)
        for note in short_run_notes(namespace.plot, "the curves stop where the shortest run does"):
            print(note)
        print(f"wrote {namespace.png}")
        return 0
    if namespace.summary:
        from_start = namespace.first is not None
        batches = namespace.first if from_start else namespace.last
        print(summary_table(namespace.summary, batches, from_start=from_start))
        return 0
    keep_freed_memory()  # driving and training allocate alike every step (prediction.allocator)
    if namespace.evaluate:
        rows = [
            (
                path,
                evaluate_policy(
                    path,
                    namespace.eval_steps,
                    namespace.eval_envs,
                    namespace.eval_seed,
                    namespace.eval_actions,
                ),
            )
            for path in namespace.evaluate
        ]
        print(evaluation_table(rows))
        return 0
    csv_path = train(args)
    print(f"wrote {csv_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
