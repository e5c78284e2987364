# HPNet on INTERACTION (multi-agent track), the paper's setup (supplementary, implementation
# details): AdamW, lr 3e-4, weight decay 1e-4 (not on biases, norms, embeddings), batch size 16,
# 64 epochs, linear warm-up then cosine decay, horizontal flip 0.5 and lane occlusion 0.2, no agent
# occlusion; the best checkpoint is chosen by validation minJointFDE.
# python training/joint.py --config configs/interaction.yaml --data-root PATH [key=value ...]
model_config: configs/model/interaction.yaml
model: {}
data_source: auto
output: runs/interaction
epochs: 64
batch_size: 16
eval_batch_size: 32
lr: 3.0e-4
min_lr_ratio: 0.0
weight_decay: 1.0e-4
warmup_epochs: 1.0
grad_clip: 5.0
flip_prob: 0.5
lane_occlusion: 0.2
seed: 0
amp: bf16
num_plots: 4
