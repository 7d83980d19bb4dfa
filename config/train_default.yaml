# The shipped default model: ResNet-18 DepthNet, DFA + VDA, trained on rcvc_synth data
# (render it with: rcvc_synth --out build/data/synth --drives 14 --test-drives 2 --frames 200 --seed 1).
# Sized so the 2-core CPU gets through it in well under two hours; resumable with --resume.
data: build/data/synth
split: splits/synthetic/train_files.txt
out: build/train/default
width: 320
height: 96
num_layers: 18
batch_size: 4
learning_rate: 1e-4     # from scratch (no ImageNet weights here), Monodepth2's rate
lr_step_epochs: 4       # then 1e-5
lr_decay: 0.1
epochs: 40
max_steps: 2000
cross_view_warmup: 800 # photometric only first: from scratch, early DFA/VDA collapse the disparity
seed: 0
checkpoint_every: 250
log_every: 25
trained_on: rcvc_synth seed 1, 12 drives x 200 frames (2376 snippets), trained at 320x96
