"""Switch-agnostic estimators of impulsive plants (numpy/scipy only, no Gymnasium).

The annihilation estimator of the seed paper arrives with its own release; this package
is the layer the envs and agents build on.
"""
