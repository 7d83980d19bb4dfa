# Cross-view consistency of the depth network on one window of three successive frames
# (t-1, t, t+1), from rcvc_depth/AdaptationNodelet: the training objective's terms with
# the weights the window arrived to (before any fine-tuning step on it). Lower is more
# self-consistent; a value that stays high means the depth is not to be trusted now.
std_msgs/Header header   # the reference frame t's header (stamp and frame_id)
time previous_stamp      # frame t-1
time next_stamp          # frame t+1
string pose_source       # "tf" (odom -> camera) or "posenet"

float32 photometric      # L_ph: SSIM + L1 reprojection error, per-pixel minimum, automasked
float32 smoothness       # L_sm: edge-aware disparity smoothness
float32 reconstruction   # L_RE: OffsetNet's image alignment error
float32 feature_alignment  # L_DF: depth-feature alignment error (normalised)
float32 dfa              # L_DFA = L_RE + L_DF
float32 vda              # L_VDA: KL divergence of the voxel densities of the two clouds
float32 total            # the weighted objective

bool held_out            # kept for the guard, never trained on
bool updated             # a fine-tuning step on this window was kept
bool rolled_back         # a fine-tuning step on this window was undone by the guard
uint64 step              # fine-tuning steps kept so far
uint64 weights_version   # the last weights handed to the depth nodelet (0: none)
float32 step_time        # seconds spent on this window (consistency + fine-tuning)
