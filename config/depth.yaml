# Parameters of rcvc_depth/DepthNodelet (private namespace). Loaded by launch/depth.launch;
# without ~model the nodelet loads the package's models/default_metric.rcvc. Entries
# marked (dynamic) can also be changed at run time with dynamic_reconfigure, e.g.
#   rosrun dynamic_reconfigure dynparam set /camera/rcvc_depth scale_factor 2.0
# (Debian ships dynparam and the Python client dynamic_reconfigure.client, not
# rqt_reconfigure; both need /usr/bin/python3, i.e. /usr/bin first on PATH).

# --- model and inference -------------------------------------------------------------
# model: set by the launch file's `model` arg: a .rcvc checkpoint, or
#        "untrained:640x192" for a random-weight ResNet-18 (plumbing and timing only).
device: cpu            # torch device: cpu, cuda, cuda:1 (falls back to cpu without CUDA)
num_threads: 0         # LibTorch intra-op threads; 0 = hardware concurrency (see OMP_WAIT_POLICY
                       # in launch/depth.launch: without it, shared cores make 2 threads slow)
warm_up: true          # two forwards of a random image at the model's size before the first frame,
                       # so that frame does not pay each convolution's kernel choice (diagnostics:
                       # "warm-up (ms)", "convolution sizes first met by frames")
queue_size: 5          # subscriber queue (image + camera_info are paired from it: 1 loses pairs
                       # when the CPU is busy); the worker keeps only the newest frame anyway
image_transport: raw   # transport of the input image (raw, compressed, ... if installed)

# Optional crop of the input (pixels) before resizing to the model input, e.g. to cut
# a car hood: crop_width / crop_height 0 = no crop.
crop_x: 0
crop_y: 0
crop_width: 0
crop_height: 0

# Size of depth/image, depth/camera_info and depth/points: "model" (the network's input
# size, e.g. 640x192) or "input" (the (cropped) camera image size).
output_size: model

# --- scale ------------------------------------------------------------------------------
# depth/image and depth/points are metres (REP 118) and carry nothing else:
# none:          the model's own units, published only when its card says metric. A
#                mono-trained (relative) model's depth is right only up to an unknown
#                scale: with none, depth/image and depth/points stay silent (diagnostics
#                WARN says why); ask for it by name with publish_relative.
# fixed:         depth x scale_factor (e.g. 5.4 for a stereo-trained Monodepth2 model).
# camera_height: fit the road plane (PCL RANSAC) to the lower image part every frame,
#                scale = camera_height / fitted height, median of the last
#                ground_window valid fits; until the first valid fit nothing metric is
#                published (diagnostics WARN says so).
scale_mode: none
scale_factor: 1.0           # (dynamic) metres per model unit, scale_mode fixed
camera_height: 1.65         # (dynamic) optical centre above the road in metres (KITTI: 1.65)
ground_roi_top: 0.55        # fit rows below this fraction of the image height
ground_max_tilt_deg: 15.0   # reject planes tilted more than this from the camera's level
ground_window: 15           # frames in the median smoothing window
ground_min_inlier_ratio: 0.25  # share of the region's points that must lie on the plane
ground_min_texture: 0.01    # no fit when the image's ground region varies less (std, share of
                            # full scale): a blank frame's "road" is the network's prior
publish_relative: false     # true: also depth_relative/image + depth_relative/camera_info,
                            # 32FC1 in the model's own units before any scale (any scale_mode)

# --- outputs ----------------------------------------------------------------------------
min_depth: 0.1         # (dynamic) nearer points become NaN in depth/points (0 = off)
max_depth: 80.0        # (dynamic) farther points become NaN in depth/points (0 = off)
edge_threshold: 0.0    # (dynamic) > 0: points at depth edges (a neighbour differs by more than
                       # this fraction) become NaN in depth/points; docs/mapping.md
flip_confidence: false # (dynamic) true: a second inference on the mirrored image; depth/confidence
                       # (32FC1) = min/max of the two depths in (0, 1]; twice the inference time
min_confidence: 0.0    # (dynamic) with flip_confidence: points below it become NaN in depth/points
decimation: 1          # (dynamic) depth/points keeps every n-th pixel (still organized)
voxel_leaf: 0.0        # (dynamic) > 0: voxel-grid downsample of depth/points (unorganized)
publish_rgb: true      # depth/points carries packed rgb from the camera image
target_frame: ""       # "" = camera optical frame (octomap_server, voxblox); else tf2 target
tf_timeout: 0.1        # seconds to wait for the transform to target_frame
color_auto: true       # (dynamic) depth/image_color range from each frame's 2..98 % depths
color_min_depth: 1.0   # (dynamic) fixed colour range, nearest (warm) ...
color_max_depth: 50.0  # (dynamic) ... farthest (cool)
