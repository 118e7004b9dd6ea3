# E = mu E_p + lambda E_s + xi E_h (paper Sec. 3.3; values from the paper's Sec. 4), plus the road
# depth-plane term E_r (losses/road_depth.py), which is off here: in its first quickstart on the
# KITTI-like world (0.03, routing plane; BENCHMARKS.md, issue 9 C) it pulled the plane 1.9 deg off in
# pitch towards a depth that was still 3x too far. `loss=road_depth` turns it on; `loss=paper` is this
# file by name.
mu: 1.0
lambda: 0.001
xi: 0.1
alpha: 0.85
scale_mode: height   # height: depth s * D with s = h_c / h_t in every loss; none: D as predicted
automask: true
road_depth: 0.0            # weight of E_r; 0 turns it off (loss=road_depth: 0.03)
road_depth_routing: plane  # plane: the Ground-CNN (normal and h_t, hence the scale) follows the road's depth, the depth
                           # stays the paper's; both | depth (plane detached) are the alternatives
road_depth_ramp_steps: 0   # the weight rises linearly from 0 over this many optimizer steps
road_depth_max_m: 30.0     # road pixels whose plane-induced depth is beyond this are left out (near the horizon)
