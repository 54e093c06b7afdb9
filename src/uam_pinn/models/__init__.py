"""Models: the vectorised ensemble, the paper's PINN and its loss terms, GMR, the naive
baselines, the one ``Predictor`` interface and the model files.

May import: ``physics``, ``data``, ``io``, ``errors``. Never training, evaluation or above.
"""
