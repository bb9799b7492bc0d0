# colour-hdri camera_response_functions_Debevec1997 defaults: Grossberg 2003 histogram samples, l_s = 30
op: calibration.debevec
args: {samples: 1000, sampling: histogram, smoothness: 30.0, weights: colour}
