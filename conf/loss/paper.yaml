# The paper's E = mu E_p + lambda E_s + xi E_h exactly (Sec. 3.3; weights from Sec. 4), by name: the
# same as the default group, which keeps the road depth-plane term off.
defaults:
  - default
  - _self_

road_depth: 0.0
