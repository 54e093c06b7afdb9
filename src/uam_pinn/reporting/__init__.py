"""Reporting: every figure, table and plot file, ``REPORT.md`` and paper Table 1.

May import: ``evaluation``, ``models``, ``data``, ``physics``, ``io``, ``errors``.
"""
