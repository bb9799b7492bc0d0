# cv2.createCalibrateDebevec() defaults: 70 grid samples, lambda 10, OpenCV's triangle weights
op: calibration.debevec
args: {samples: 70, sampling: grid, smoothness: 10.0, weights: opencv}
