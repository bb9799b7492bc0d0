# cv2.createTonemapReinhard() (gamma 1.0, intensity 0, light_adapt 1, color_adapt 0): min-max stretch, OpenCV's BGR
# grey, the key from log(max(grey, 1e-4)), final min-max stretch
op: tonemap.reinhard2005
args: {variant: opencv, gamma: 1.0, intensity: 0.0, light_adapt: 1.0, color_adapt: 0.0}
