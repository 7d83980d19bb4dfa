# Stage between the metric and the relative model: PoseNet alone, regressed onto the
# drives' known poses with the rotation entries weighted 10x (at equal weights the metric
# run's PoseNet learnt only the mean speed and a constant yaw: rcvc_eval --poses scored it
# worse than assuming no rotation). DepthNet and OffsetNet are frozen; the known poses warp
# the sources, so L_ph is logged but reaches no trained weight.
data: build/data/synth
split: splits/synthetic/train_files.txt
out: build/train/posenet
width: 320
height: 96
num_layers: 18
batch_size: 4
learning_rate: 1e-4
lr_step_epochs: 100
lr_decay: 0.1
epochs: 40
max_steps: 2000
pose_source: dataset
pose_supervision: 1
pose_rotation_weight: 10
train_parts: pose
no_dfa: true
no_vda: true
seed: 0
checkpoint_every: 250
log_every: 50
trained_on: rcvc_synth seed 1, 12 drives x 200 frames (2376 snippets), 320x96, known poses (metric)
