# The most accurate HPNet this project trains in 60 minutes on its 2-core CPU machine (issue 11):
# the small model (configs/model/small.yaml: D = 32, 1 TFA layer; streams at >= 50 env steps/s)
# with proposals as residuals over the constant-velocity baseline's modes, the score loss
# labelled by the best refined mode, on every recording of the data roots. docs/model.md
# ("Real-data ablations", "The 60-minute CPU recipe") gives the measurements behind each choice.
#
#   OMP_NUM_THREADS=1 torchrun --standalone --nproc_per_node 2 training/joint.py \
#       --config configs/interaction_cpu.yaml --data-root $HPNET_INTERACTION_ROOT \
#       train_roots=[/path/to/interaction-more]
#
# Two processes of one thread each (DDP over gloo; batch_size is per process: 2 x 8 = 16 scenes
# a step): 13.8 training scenes/s, against 9.9 for one process on one thread and 9.6 for one
# process on two threads (60 steps each, same data, one after the other on the loaded machine;
# the small model's step is per-operation overhead, which a second thread does not share out).
# 4 epochs of the 15,901 training cases (3,976 steps) fill the 60 minutes on the quiet machine
# (about 1.1 steps/s); time_budget_min stops a slower machine in time (the cosine schedule is
# then nearly at its end, so little is lost). Training: the first 80 % of
# every recording of data_root plus every frame of the train_roots recordings; validation: the
# last 20 % of data_root's recordings.
model_config: configs/model/small.yaml
model: {trajectory_prior: constant_velocity_modes}
data_source: recordings
output: runs/interaction_cpu
epochs: 4
batch_size: 8
eval_batch_size: 32
lr: 1.0e-3
min_lr_ratio: 0.0
weight_decay: 1.0e-4
warmup_epochs: 0.1
grad_clip: 5.0
flip_prob: 0.5
lane_occlusion: 0.2
loss_score_target: refined
seed: 0
time_budget_min: 60.0
num_plots: 4
