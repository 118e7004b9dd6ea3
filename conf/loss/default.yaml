# E = mu E_p + lambda E_s + xi E_h (paper Sec. 3.3; values from the paper's Sec. 4) + road_depth E_r, the
# road depth-plane term (losses/road_depth.py, this project's addition): the road pixels' depth must
# agree with the depth the Ground-CNN's plane induces there. Without it the paper's terms leave depth,
# translation and h_t free to scale together, and the quickstart's depth came out 1.7x too far with the
# plane tilted 1.1 deg forward (BENCHMARKS.md, issue 9). E_v, the vertical-structure term, gives the
# Ground-CNN's tilt a label from each frame's walls and poles, which the homography term could not while
# the Pose-CNN's errors move the road more than the tilt does. `loss=paper` is the paper's energy
# (road_depth 0, vertical 0).
mu: 1.0
lambda: 0.001
xi: 0.1
alpha: 0.85
scale_mode: height   # height: depth s * D with s = h_c / h_t in every loss; none: D as predicted
automask: true
road_depth: 0.1            # weight of E_r; 0 turns it off (loss=paper)
road_depth_routing: both   # both: E_r trains the depth and the Ground-CNN; depth: the plane is a detached target (the road's
                           # depth takes the plane's scale); plane: the depth is (README; BENCHMARKS.md, issue 9, C)
road_depth_ramp_steps: 0   # the weight rises linearly from 0 over this many optimizer steps
road_depth_max_m: 30.0     # road pixels whose plane-induced depth is beyond this are left out (near the horizon)
lateral: 0.0               # weight of E_l, the lateral motion prior (losses/motion.py): a car does not slide sideways
vertical: 1.0              # weight of E_v (losses/vertical.py): the Ground-CNN's normal against the up direction of each
                           # frame's vertical structures (geometry/verticals.py; labels from data.vertical_labels)
step_sweep: 0.0            # weight of E_t (losses/step_sweep.py): the Pose-CNN's step along the road against the length
                           # whose road homography fits best, searched along the road's forward direction, with the yaw;
                           # off: it did not teach the quickstart's Pose-CNN the speed (BENCHMARKS.md, issue 9 C)
step_sweep_max_m: 3.0      # the searched lengths: 0 to this, in metres a frame pair (KITTI: at most about 2.5 m at 10 Hz)
step_sweep_resolution_m: 0.1
step_sweep_rotation_deg: 1.0   # the rotation's yaw is searched over +-this around the Pose-CNN's at the best length,
step_sweep_rotation_resolution_deg: 0.25   # then the length once more (0: not searched)
step_sweep_downsample: 2   # the sweep scores the road at 1/this of the training resolution
vehicle_contact: 0.0       # weight of E_c (losses/vehicle_contact.py): a vehicle is no farther than where the ray of its
                           # column's lowest vehicle pixel meets the Ground-CNN's plane (masks: data.vehicle_masks, a
                           # segmenter's vehicle classes); against moving cars' depth (BENCHMARKS.md, issue 9 D)
vehicle_contact_max_height_m: 1.4   # bounds the column's vehicle pixels up to this height above the ground there
vehicle_contact_max_m: 40.0         # columns whose ceiling is beyond this (near the horizon) are left out
height_prior: 0.0          # weight of E_a (losses/scale.py): ((mean h_t - h_c) / sd)^2 over the batch, holding the gauge
                           # that D and h_t share (every term but the homography's is unchanged if both scale); E_c
                           # alone walked h_t from 1.65 to 1.34 m in long44 (BENCHMARKS.md, issue 9 D)
height_prior_sd_m: 0.05    # the prior's sd in metres (KITTI's camera height: 1.637 +- 0.055 m)
