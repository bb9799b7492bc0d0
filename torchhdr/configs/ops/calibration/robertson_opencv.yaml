# cv2.createCalibrateRobertson() defaults: 30 iterations, threshold 0.01, OpenCV's Gaussian-like weights, raw curve
op: calibration.robertson
args: {max_iter: 30, threshold: 0.01, levels: 256, weights: gaussian, finalize: false}
