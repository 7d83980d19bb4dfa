# The shipped default model: ResNet-18 DepthNet, DFA + VDA, trained on rcvc_synth data.
# Run the whole recipe with scripts/train_default.sh (renders the data when missing,
# resumable: rerun it after an interruption). Its step-600 checkpoint is the common
# start of the ablation (scripts/ablation.sh).
data: build/data/synth
split: splits/synthetic/train_files.txt
out: build/train/default
width: 320
height: 96
num_layers: 18
batch_size: 4
learning_rate: 1e-4     # from scratch (no ImageNet weights here), Monodepth2's rate
lr_step_epochs: 4       # then 1e-5 (epoch 4 starts after the last step here)
lr_decay: 0.1
epochs: 40
max_steps: 1600
# Steps before L_DF and L_VDA join; OffsetNet learns L_RE meanwhile. From scratch, the
# cross-view terms on an untrained DepthNet pull it to a constant disparity.
cross_view_warmup: 600
# Weights (rcvc_train defaults; the paper has beta = gamma = 0.05, see docs/training.md).
dfa_weight: 0.05        # beta, on L_RE
df_weight: 0.005        # on the normalised L_DF
vda_weight: 0.005       # gamma
seed: 0
checkpoint_every: 100
log_every: 25
trained_on: rcvc_synth seed 1, 12 drives x 200 frames (2376 snippets), trained at 320x96
