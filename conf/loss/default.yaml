# E = mu E_p + lambda E_s + xi E_h (paper Sec. 3.3; values from the paper's Sec. 4)
mu: 1.0
lambda: 0.001
xi: 0.1
alpha: 0.85
scale_mode: height   # height: depth s * D with s = h_c / h_t in every loss; none: D as predicted
automask: true
