"""Training: pairs as tensors, the per-shard fitting loop with checkpoints and resume, and the
ensemble specs (PINN, physics-free, standard NN) trained through an executor.

May import: ``models``, ``data``, ``physics``, ``io``, ``errors``. The executor that runs shards
is handed in by the caller (``uam_pinn.pipeline.executors``), never imported here.
"""
