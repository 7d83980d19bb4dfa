# Parameters of rcvc_depth/AdaptationNodelet (private namespace). Loaded by
# launch/adaptation.launch, which also sets ~model (the same file as the depth nodelet's).

# --- model -------------------------------------------------------------------------------
device: cpu              # torch device: cpu, cuda, cuda:1 (falls back to cpu without CUDA)
num_threads: 1           # LibTorch intra-op threads of the adaptation worker (the depth
                         # nodelet has its own; on a small CPU leave it a core)
model_key: depth         # registry key shared with the depth nodelet's ~model_key: the
                         # weights fine-tuned here go to the depth nodelet(s) with this key

# --- windows -----------------------------------------------------------------------------
# A window is three accepted frames (t-1, t, t+1). A frame is accepted when at least
# stride_frames frames have arrived since the last accepted one AND (stride_metres > 0,
# with TF) the camera moved at least stride_metres: a stopped car feeds no windows.
stride_frames: 1
stride_metres: 0.0
# Poses between the frames: false = PoseNet (from the checkpoint); true = TF
# odom_frame -> the image's frame_id at each stamp (a frame without TF falls back to
# PoseNet for its window; diagnostics count them).
use_tf_poses: false
# TF translations are in metres, a mono-trained model's depth is not: pose_scale > 0
# multiplies the TF translations; 0 = automatic: 1 / depth_scale for a metric model card,
# otherwise the running median of |t PoseNet| / |t TF| over the last 50 windows (TF gives
# rotation and direction, PoseNet the model's units).
pose_scale: 0.0
odom_frame: odom
tf_timeout: 0.05         # seconds to wait for a transform

# --- consistency output --------------------------------------------------------------------
publish_error_image: true  # adaptation/error_image: 32FC1 per-pixel photometric error of
                           # frame t (model size), for rviz
use_dfa: true            # the L_RE / L_DF terms (OffsetNet from the checkpoint)
use_vda: true            # the L_VDA term
# Diagnostics warn when the total objective stays above warn_threshold for
# warn_windows windows in a row: the depth is not to be trusted right now. Measured
# totals of the shipped model: 0.02-0.05 on synthetic drives (rcvc_adapt), 0.077-0.091 on
# the six real KITTI frames (test_core_adaptation's windows); 0.2 is over twice those.
warn_threshold: 0.2
warn_windows: 5

# --- fine-tuning (off by default) ---------------------------------------------------------
fine_tune: false
learning_rate: 1.0e-5    # Adam; the offline training ran at 8e-5 with batch 4
train_parts: encoder,decoder,pose   # any of encoder, decoder (DepthNet), pose, offset
steps_per_window: 1      # optimiser steps on each window
max_update_rate: 0.0     # optimiser steps per second at most (0: as fast as windows come)
# Guard: every holdout_every-th window is never trained on (>= 2). After each update the
# objective on the latest such window is compared with its value before the update; worse
# by more than guard_threshold (relative) or not finite: the update is rolled back (the
# last good weights restored, Adam's moments reset) and the message says rolled_back.
holdout_every: 4
guard_threshold: 0.05
# Depth guard: the first anchor_frames held-out frames keep the offline model's depth; an
# update that moves the depth on them by more than drift_limit (mean |log(adapted /
# offline)|, the largest over the anchors; 0.1 ~ 10 %) is rolled back (0 = no limit; the
# drift is in the diagnostics either way). With use_tf_poses: true set 0.03: on the real
# KITTI clips known poses without a limit made the depth worse, with 0.03 better; with
# PoseNet's poses (the default) 0.03 held back most of the gain. docs/adaptation.md.
drift_limit: 0.0
anchor_frames: 4
snapshot_every: 5        # kept steps between hand-offs to the depth nodelet (0: never)
# Checkpoints (every network, atomically, <checkpoint_dir>/adapt_step<step>_<UTC>.rcvc):
# every checkpoint_every kept steps (0: only on the ~save_checkpoint service, a
# std_srvs/Trigger whose message is the path) and on shutdown when there are unsaved
# steps (save_on_shutdown). resume: start from the newest loadable one in checkpoint_dir.
checkpoint_dir: ""       # "" = no checkpoints (the service then fails and says so)
checkpoint_every: 0
save_on_shutdown: true
resume: false
