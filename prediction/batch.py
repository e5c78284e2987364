"""The scene batch: names, shapes and frames of the tensors every part of ``prediction`` shares.

One sample is a :class:`tensordict.TensorDict` with ``batch_size=[]``; a batch of ``B`` samples
(:func:`prediction.data.collate_scenes`) has ``batch_size=[B]``, agents padded to ``N`` and lanes
to ``M`` with boolean masks. Nested sub-TensorDicts carry their own batch dims:
``batch["agent"]`` has batch size ``[B, N]`` and ``batch["lane"]`` ``[B, M]``.

All positions are in the **scene frame**: the map frame translated so that ``origin`` (the mean
position of the valid agents at the last history frame) is ``(0, 0)``; no rotation. Add
``origin`` back to get map metres. ``T_all`` is the number of frames of the sample: 40 for a
training or validation case (10 history + 30 future), 10 (or any length) for history only.
``T = 10`` history steps are the prediction time steps; ``F = 30`` future frames are predicted
from each.

Keys (float tensors are float32 unless said):

========================= ==================== ==============================================
key                       shape (batched)      meaning
========================= ==================== ==============================================
``origin``                ``[B, 2]`` float64   scene-frame origin in map metres
``case_id``               ``[B]`` int64        case id, -1 when none
``scenario``              non-tensor ``[B]``   scenario / map name
``agent, position``       ``[B, N, T_all, 2]`` metres, scene frame, 0 where invalid
``agent, velocity``       ``[B, N, T_all, 2]`` m/s, scene frame
``agent, heading``        ``[B, N, T_all]``    radians, scene frame
``agent, valid``          ``[B, N, T_all]``    bool, observed at that frame
``agent, length``         ``[B, N]``           metres
``agent, width``          ``[B, N]``           metres
``agent, type``           ``[B, N]`` int64     :class:`envs.AgentType`
``agent, track_id``       ``[B, N]`` int64     vehicle id; pedestrians ``"P4"`` -> ``-4``
``agent, mask``           ``[B, N]`` bool      a real agent (not padding)
``agent, predict``        ``[B, N]`` bool      scored by the joint metrics
``agent, interest``       ``[B, N]`` bool      ``interesting_agent``
``agent, target``         ``[B, N, T, F, 2]``  only with futures: scene-frame positions of
                                               frames ``t+1 .. t+F`` for history step ``t``
``agent, target_valid``   ``[B, N, T, F]``     bool, the target frame was observed
``lane, position``        ``[B, M, 2]``        centerline midpoint (point at half length)
``lane, heading``         ``[B, M]``           centerline direction at the midpoint, radians
``lane, length``          ``[B, M]``           metres
``lane, type``            ``[B, M]`` int64     :data:`LANE_SUBTYPES` index of the subtype
``lane, points``          ``[B, M, P, 2]``     centerline resampled to ``P = 11`` points
                                               equally spaced by arc length, scene frame
``lane, left_bound``      ``[B, M, P, 2]``     left bound polyline, resampled the same way
                                               (``P = 11``, in the driving direction), scene
                                               frame; read by the model only with
                                               ``HPNetConfig.lane_boundaries``
``lane, right_bound``     ``[B, M, P, 2]``     right bound polyline, likewise
``lane, mask``            ``[B, M]`` bool      a real lane (not padding)
``lane, relation``        ``[B, M, M]`` int64  ``relation[b, i, j]``: how lane ``j`` relates to
                                               lane ``i``: 0 none, 1 predecessor, 2 successor,
                                               3 left neighbour, 4 right neighbour (one hop;
                                               the model derives multi-hop predecessor /
                                               successor relations from it,
                                               ``HPNetConfig.lane_hops``)
========================= ==================== ==============================================

History step ``t`` (0-based, ``0 .. T-1``) is frame ``t`` of the sample; its target is frames
``t+1 .. t+F``. The model's outputs (:class:`prediction.HPNet`) are in the scene frame too.
"""

from __future__ import annotations

HISTORY_STEPS = 10
FUTURE_STEPS = 30
LANE_POINTS = 11

LANE_SUBTYPES: tuple[str, ...] = (
    "road",
    "highway",
    "crosswalk",
    "walkway",
    "bicycle_lane",
    "stop_line_area",
    "other",
)
"""Lane type vocabulary; a subtype not listed maps to ``"other"``."""

RELATION_NONE, RELATION_PREDECESSOR, RELATION_SUCCESSOR, RELATION_LEFT, RELATION_RIGHT = range(5)
NUM_RELATIONS = 5
