# cv2.createTonemapDrago() (gamma 1.0, saturation 1.0, bias 0.85): min-max stretch, OpenCV's BGR grey, final stretch
op: tonemap.drago2003
args: {variant: opencv, gamma: 1.0, saturation: 1.0, bias: 0.85}
