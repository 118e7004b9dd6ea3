# The paper's energy plus the road depth-plane term E_r = mean |log D - log G| on road pixels
# (losses/road_depth.py). 0.03 = 0.3 x xi, where the scale/pitch valley of xi E_h + road_depth E_r on
# GT is twenty times steeper than E_h's (BENCHMARKS.md, issue 9 B). Not the default: see issue 9 C.
defaults:
  - default
  - _self_

road_depth: 0.03
