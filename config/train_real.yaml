# The real-camera stage of the metric model (scripts/train_real.sh): the metric model
# fine-tuned on a varied synthetic town (rcvc_synth --seed 1 --vary layout,shadows,texture,
# sensor,narrow,intrinsics: docs/training.md "A renderer that varies what a camera sees")
# and the two real KITTI odometry drives at once, every
# drive warped with its known poses (metric), each with its own intrinsics; the gray real
# frames are replicated to three channels. kitti_object (frames with LiDAR) is evaluation
# only: rcvc_train refuses it.
data: build/data/synth_real=0.5, ../shared/data/real/kitti_odometry_clip1=0.25, ../shared/data/real/kitti_odometry_clip2=0.25
split: splits/synthetic/train_files.txt
out: build/train/real
width: 320
height: 96
num_layers: 18
batch_size: 4
learning_rate: 1e-4
lr_step_epochs: 100
lr_decay: 0.1
epochs: 40
max_steps: 1000
pose_source: dataset
pose_supervision: 1
pose_rotation_weight: 10   # as the PoseNet stage of the metric model (docs/training.md)
# The depth is learnt for a camera of fx / width 0.58 (KITTI's) and scaled by each drive's
# own (the town's focal lengths vary 0.45-1.2); the card keeps it for inference.
focal_reference: 0.58
# L_ph + L_sm only in this stage (the shipped model's was run so): with DFA + VDA a step
# took twice as long, and the ablation has not yet shown them to help (docs/training.md).
# no_dfa / no_vda false in a copy of this file bring the cross-view terms back (weights below).
no_dfa: true
no_vda: true
cross_view_warmup: 0       # the networks start trained
dfa_weight: 0.05           # beta, on L_RE
df_weight: -1              # L_DF at beta (the paper's)
vda_weight: 0.005          # gamma, as the metric model's recipe
seed: 0
checkpoint_every: 50
log_every: 25
trained_on: rcvc_synth seed 1 --vary layout,shadows,texture,sensor,narrow,intrinsics (12 drives, 2376 snippets, half of each epoch) + real KITTI odometry clip1 and clip2 (gray, 49 snippets each, a quarter each), 320x96, known poses (metric), depth for fx/width 0.58 scaled by each camera's, from the synthetic metric model
