# The embedded quickstart: no download. The first run records simulator traffic on a procedural
# intersection as INTERACTION case files into <output>/data (reused on later runs; when the
# simulator, envs.generate, is not installed, training/quickstart_data.py generates route-following
# traffic instead), then trains the small HPNet on it and prints HPNet against the
# constant-velocity baseline on the held-out episodes.
# python training/joint.py --config configs/quickstart.yaml
#
# Tuned for a 10-minute run on a 2-core CPU: 12 episodes (about 270 training and 54 validation
# cases), a short schedule at a high learning rate with small batches, and no augmentation (flip
# and lane occlusion regularise long runs; over 5 epochs they only slow the fit). time_budget_min
# ends training early on a slower machine; the best epoch so far is then evaluated.
# No dropout either: dropout noise is drawn independently per mode, so in a short run it, not
# the mode, decides which of the K near-identical proposals wins the winner-takes-all loss, and
# the modes drift back together (docs/model.md, "Mode diversity").
model_config: configs/model/small.yaml
# Issue 11's two choices, without which the 5-epoch run ends with six near-identical modes
# (minJointFDE 3.70 m against 1.44 m with them, docs/model.md, "Mode diversity"): the proposal is
# a correction of the constant-velocity baseline's six modes, and the scores are trained on the
# refined trajectories.
model: {dropout: 0.0, trajectory_prior: constant_velocity_modes}
loss_score_target: refined
data_source: quickstart
output: runs/quickstart
quickstart_scenario: intersection
quickstart_episodes: 12
quickstart_seed: 0
epochs: 5
batch_size: 4
eval_batch_size: 16
lr: 3.0e-3
min_lr_ratio: 0.05
weight_decay: 1.0e-4
warmup_epochs: 0.25
grad_clip: 5.0
flip_prob: 0.0
lane_occlusion: 0.0
seed: 0
time_budget_min: 8.0
num_plots: 4
