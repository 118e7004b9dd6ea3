# E = mu E_p + lambda E_s + xi E_h + road_depth E_r. mu, lambda, xi and alpha are the paper's (Sec. 4);
# E_r, the road depth-plane consistency (losses/road_depth.py), is this project's addition: it ties the
# Ground-CNN's plane and the metric scale to the depth of the road pixels (BENCHMARKS.md measures what
# it buys). `loss=paper` is the paper's E alone.
mu: 1.0
lambda: 0.001
xi: 0.1
alpha: 0.85
scale_mode: height   # height: depth s * D with s = h_c / h_t in every loss; none: D as predicted
automask: true
road_depth: 0.03           # weight of E_r (0.3 x xi: the valley probe in BENCHMARKS.md); 0 turns it off
road_depth_routing: plane  # plane: the Ground-CNN (normal and h_t, hence the scale) follows the road's depth, the depth
                           # stays the paper's (no pull towards a prior plane during the Ground-CNN's warm-up);
                           # both | depth (plane detached) are the alternatives
road_depth_ramp_steps: 0   # the weight rises linearly from 0 over this many optimizer steps
road_depth_max_m: 30.0     # road pixels whose plane-induced depth is beyond this are left out (near the horizon)
