# flow.gradient_constancy "accurate" mode: after the solve of each of the 4 finest levels, pixels near flow edges
# try the flows of pixels 1-96 px away in 8 directions and keep the best exposure-invariant census match (2 rounds),
# then unmatched pixels (occlusions) take the flow of the most similar-coloured matched neighbour, and the finest
# level is re-solved once. Middlebury motorcycle (2 stops re-exposed): EPE 1.435 px against 2.744 px with the
# defaults, about 1.9x their time (3.4-3.9 s for the 0.37 MP pair on 2 cores). Use: `preset: accurate` in a step.
op: flow.gradient_constancy
args: {select_iterations: 2, fill_threshold: 0.1}
