"""Simulation: the Lift+Cruise vehicle model, plans, controller, turbulence, the vectorised
integrator and the data-set writer.

May import: ``physics``, ``data.schema``, ``io``, ``errors``. Never the params model or tracking:
stages hand it keyword-only configs.
"""
