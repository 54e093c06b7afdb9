"""Evaluation: one-step metrics, rollouts, uncertainty scores, and the evaluation run that
returns results (``suite``).

May import: ``models``, ``data``, ``physics``, ``sim`` (the vehicle's rigid body), ``io``,
``errors``. Never ``reporting``: evaluation returns results, reporting draws them.
"""
