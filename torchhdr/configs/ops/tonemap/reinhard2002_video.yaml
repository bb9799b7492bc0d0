# Kang et al. 2003 HDR video tone mapping (seed 003 eq. 15): key from the current and previous frame (B = time),
# no per-frame white point (eq. 3), so the curve does not flicker with the brightest pixel
op: tonemap.reinhard2002
args: {temporal: 2, white: .inf}
