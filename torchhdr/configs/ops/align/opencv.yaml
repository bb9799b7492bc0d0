# cv2.createAlignMTB() defaults (max_bits 6, exclude_range 4, every frame against the middle one): the same shifts
# as AlignMTB.process / calculateShift on the BGR frames (tests/align/test_mtb.py checks equality)
op: align.mtb
args: {method: opencv, max_bits: 6, exclude_range: 0.01568627450980392, pairs: reference}
