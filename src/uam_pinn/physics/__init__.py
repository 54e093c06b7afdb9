"""Physics: the one 6-DOF implementation, frames, atmosphere, physical constants.

Owns the equations of motion (``eom``, numpy and torch through ``backend``) used by the
simulator, the PINN loss and any grey-box model. May import: numpy, torch; nothing of uam_pinn
outside ``physics``.
"""
