# The shipped relative model (models/default.rcvc): ResNet-18 DepthNet, DFA + VDA, with
# PoseNet's poses (the paper's setting: no odometry needed; the depth has no metric
# scale, use scale_mode camera_height in the nodelet). Fine-tuned from the metric run's
# best checkpoint (config/train_metric.yaml): started from scratch with PoseNet, the
# depth settled at ~1/158 of metres and the near road sat on the 0.1 depth floor
# (docs/training.md). Run the recipe with scripts/train_default.sh (resumable).
data: build/data/synth
split: splits/synthetic/train_files.txt
out: build/train/relative
width: 320
height: 96
num_layers: 18
batch_size: 4
learning_rate: 1e-4
lr_step_epochs: 100
lr_decay: 0.1
epochs: 40
max_steps: 20000
pose_source: posenet
cross_view_warmup: 0    # the metric run's networks are already warmed up
dfa_weight: 0.05        # beta, on L_RE
df_weight: -1           # L_DF at beta = 0.05, the paper's (stable from the metric model)
vda_weight: 0.005       # gamma; the paper's 0.05 collapsed the depth (docs/training.md)
seed: 0
checkpoint_every: 100
log_every: 25
trained_on: rcvc_synth seed 1, 12 drives x 200 frames (2376 snippets), 320x96, PoseNet poses (relative), from the known-pose model
