# The shipped metric model (models/default_metric.rcvc): ResNet-18 DepthNet, DFA + VDA,
# warped with the drives' known poses (poses.txt: the odometry a robot has), so the
# depth comes out in metres (the card says metric, scale 1). PoseNet is trained beside
# by regression onto the same poses (online adaptation uses it where there is no TF).
# Run the recipe with scripts/train_default.sh (resumable).
data: build/data/synth
split: splits/synthetic/train_files.txt
out: build/train/metric
width: 320
height: 96
num_layers: 18
batch_size: 4
learning_rate: 1e-4     # from scratch (no ImageNet weights here), Monodepth2's rate
lr_step_epochs: 100     # no drop within the session's budget
lr_decay: 0.1
epochs: 40
max_steps: 20000
pose_source: dataset
pose_supervision: 1
# The disparity heads start at 10 m instead of Monodepth2's ~0.2 (sigmoid 0.5): a metric
# street (3-80 m) is then within reach of the first steps (docs/training.md).
init_depth: 10
cross_view_warmup: 600
dfa_weight: 0.05        # beta, on L_RE
# On the normalised L_DF: 0.005 for steps 1-836, then -1 (= beta = 0.05, the paper's) from
# the command line (scripts/train_default.sh): stable once the depth is trained.
df_weight: 0.005
vda_weight: 0.005       # gamma; the paper's 0.05 collapsed the depth within 15 steps
seed: 0
checkpoint_every: 100
log_every: 25
trained_on: rcvc_synth seed 1, 12 drives x 200 frames (2376 snippets), 320x96, known poses (metric)
