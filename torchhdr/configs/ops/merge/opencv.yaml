# cv2.createMergeDebevec(): triangle weights on 8-bit levels, averaged over channels and shared by all channels
op: merge.debevec
args: {weights: opencv, weight_mode: mean}
