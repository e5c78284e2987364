"""Export a training checkpoint's weights for shipping: ``model``, ``model_config`` and
``train_config`` (for the record), without the optimiser, scheduler and RNG states.

    python training/export.py RUN/best.pt hpnet_marl/assets/hpnet_small_interaction.pt

The export is written atomically with its digest (:func:`training.checkpoint.save_checkpoint`)
and loads wherever a checkpoint is read for its weights (``--eval-only``, ``--test``,
``HPNetForecaster.from_checkpoint``); ``--resume`` refuses it, naming the missing fields.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

if __package__ in (None, ""):  # run as a file: make the project importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from training import checkpoint as ckpt

KEPT = ("model", "model_config", "train_config")
"""The keys an export keeps (``train_config`` only when the source has it)."""


def export_weights(source: str | Path, destination: str | Path) -> dict[str, object]:
    """Write the weights-only export of ``source`` to ``destination``; return what was written.

    Raises:
        CheckpointError: ``source`` is unreadable, corrupted, or has no ``model`` /
            ``model_config``.
    """
    state = ckpt.load_checkpoint(source, allow_export=True)
    missing = [key for key in KEPT[:2] if key not in state]
    if missing:
        raise ckpt.CheckpointError(
            f"{source}: field {missing[0]!r}: expected it in a checkpoint to export"
        )
    exported = {key: state[key] for key in KEPT if key in state}
    ckpt.save_checkpoint(destination, exported)
    return exported


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; a bad checkpoint is one ``error:`` line and exit status 2."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source", help="a checkpoint written by training/joint.py")
    parser.add_argument("destination", help="the export to write")
    args = parser.parse_args(argv)
    try:
        export_weights(args.source, args.destination)
    except ckpt.CheckpointError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {args.destination} ({Path(args.destination).stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
