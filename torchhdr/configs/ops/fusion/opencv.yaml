# cv2.createMergeMertens().process on BGR 8-bit frames: exponents (contrast 1, saturation 1, exposure 0), grey from
# COLOR_RGB2GRAY applied to BGR data, OpenCV's float32 operation order (its weights in flat regions are rounding
# noise), pyramid depth floor(log2(min(H, W))), no clipping. Matches cv2 to ~2e-4/255 on ../shared/data/fusion.
op: fusion.mertens
args: {contrast: 1.0, saturation: 1.0, exposedness: 0.0, sigma: 0.2, grey: opencv, levels: null, clip: false, arithmetic: opencv}
