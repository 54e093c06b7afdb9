"""Simulation: the Lift+Cruise vehicle model, rotor aerodynamics, plans, controller,
turbulence, the sensor model, the vectorised integrator, the data-set writer and ``fly``.

May import: ``physics``, ``data.schema``, ``io``, ``errors``. Never the params model or tracking:
stages hand it keyword-only configs.

Flying a given plan: ``from uam_pinn.sim.fly import Waypoint, fly`` (not re-exported here, so
that importing the vehicle model alone does not load the integrator).
"""
