# HPNet on the INTERACTION multi-agent track: the paper's settings (CVPR 2024, supplementary
# "Implementation Details"): one spatio-temporal attention layer, three Triple Factorized
# Attention layers, 80 m radii, 10-step spans, K = 6 joint modes, 30 future frames.
hidden_dim: 128
num_heads: 8
num_tfa_layers: 3
num_lane_layers: 1
ff_multiplier: 4
spatial_radius: 80.0
agent_radius: 80.0
temporal_span: 10
hp_span: 10
num_modes: 6
future_steps: 30
history_steps: 10
dropout: 0.1
output_mode: joint
use_agent_attention: true
use_hp_attention: true
use_mode_attention: true
# Stage 2 (refinement) frame: "current" reads stage 1's edges at the agents' poses (the model
# before issue 11; absent from older checkpoints), "midpoint" rebuilds them per mode around each
# proposal's midpoint pose (docs/model.md, "Architecture").
refine_frame: current
