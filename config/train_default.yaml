# The shipped relative model (models/default.rcvc): the paper's setting, the source frames
# warped with PoseNet's poses, DFA + VDA; relative depth (the card says so: use
# scale_mode camera_height in the nodelet). Fine-tuned from the metric model's DepthNet
# with a PoseNet that was first taught the rotation (config/train_posenet.yaml): from
# scratch the free gauge of monocular training pinned the depth to its floor, and with
# the metric run's own PoseNet (constant yaw) the depth collapsed within 75 steps
# (docs/training.md). Run the recipe with scripts/train_default.sh (resumable).
data: build/data/synth
split: splits/synthetic/train_files.txt
out: build/train/relative
width: 320
height: 96
num_layers: 18
batch_size: 4
learning_rate: 2e-5     # at 5e-5 the scale drifted faster (PoseNet t / true t 0.47 vs 0.76 over steps 201-250) and val abs_rel was 0.153 at best
lr_step_epochs: 100     # no drop within the session's budget
lr_decay: 0.1
epochs: 40
max_steps: 20000
pose_source: posenet
cross_view_warmup: 0    # the networks start trained
dfa_weight: 0.05        # beta, on L_RE
df_weight: -1           # L_DF at beta too (the paper's)
vda_weight: 0.005       # gamma; the paper's 0.05 collapsed the depth within 15 steps
seed: 0
checkpoint_every: 50
log_every: 25
trained_on: rcvc_synth seed 1, 12 drives x 200 frames (2376 snippets), 320x96, PoseNet poses (relative), from the metric model
