# A small HPNet for CPU work: the quickstart, the packaged checkpoint and the tests. Same
# structure as interaction.yaml, narrower (D = 32) and shallower (1 TFA layer: streamed in
# intersection_v0 it takes about 14 ms a frame against 20 ms with 2 layers, and the quickstart
# reaches nearly the same accuracy, minJointFDE 1.310 m against 1.284 m; docs/model.md).
hidden_dim: 32
num_heads: 4
num_tfa_layers: 1
num_lane_layers: 1
ff_multiplier: 2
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
