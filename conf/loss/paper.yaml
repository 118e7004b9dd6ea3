# The paper's E = mu E_p + lambda E_s + xi E_h exactly (Sec. 3.3; weights from Sec. 4): the default group
# without the road depth-plane, vertical-structure, road step-sweep, vehicle contact and height prior terms.
defaults:
  - default
  - _self_

road_depth: 0.0
vertical: 0.0
step_sweep: 0.0
vehicle_contact: 0.0
height_prior: 0.0
