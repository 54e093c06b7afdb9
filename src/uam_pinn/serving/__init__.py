"""Serving: public loaders (``api``), the MLflow pyfunc model, registry and promotion, request
checks and the ``uam-pinn`` CLI.

May import: ``evaluation`` (rollouts), ``models``, ``data``, ``io``, ``errors``. Loading a model
never imports the training code.
"""
