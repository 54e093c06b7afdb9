"""Data: the schema (columns, units, state order), validation of data files, the outlier filter
and derivatives, the split, the scaler, and which training/evaluation pairs exist.

May import: ``physics``, ``io``, ``errors``.
"""
