# flow.gradient_constancy "accurate" mode: after the solve of each of the 4 finest levels, pixels near flow edges
# try the flows of pixels 1-96 px away in 8 directions and keep the best exposure-invariant census match (2 rounds),
# then unmatched pixels (occlusions) take the flow of the most similar-coloured matched neighbour, and the finest
# level is re-solved once; 2 warps per level instead of 3 (the selection does the large moves). Middlebury
# motorcycle (2 stops re-exposed): EPE 1.442 px against 2.744 px with the defaults, in 3.0-3.3 s for the 0.37 MP
# pair on 2 cores (defaults: 1.8-2.2 s); 1 MP pairs 3.5 s (smooth) to 9-10.5 s (motorcycle upscaled).
# Use: `preset: accurate` in a step.
op: flow.gradient_constancy
args: {select_iterations: 2, fill_threshold: 0.1, warps: 2}
