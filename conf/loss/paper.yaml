# The paper's E = mu E_p + lambda E_s + xi E_h exactly (Sec. 3.3; weights from Sec. 4): no road
# depth-plane term. `python train.py loss=paper` trains it; BENCHMARKS.md reports it beside the default.
defaults:
  - default
  - _self_

road_depth: 0.0
