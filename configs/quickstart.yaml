# The embedded quickstart: no download. The first run records simulator traffic on a procedural
# intersection as INTERACTION case files into <output>/data (reused on later runs), then trains
# the small HPNet on it and prints HPNet against the constant-velocity baseline.
# python training/joint.py --config configs/quickstart.yaml
model_config: configs/model/small.yaml
model: {}
data_source: quickstart
output: runs/quickstart
quickstart_scenario: intersection
quickstart_episodes: 40
quickstart_seed: 0
epochs: 8
batch_size: 8
eval_batch_size: 16
lr: 1.0e-3
min_lr_ratio: 0.05
weight_decay: 1.0e-4
warmup_epochs: 0.5
grad_clip: 5.0
flip_prob: 0.5
lane_occlusion: 0.2
seed: 0
num_plots: 4
