"""Conflict probability: from two aircraft's trajectory forecasts to P(loss of separation),
the time of closest approach and the miss distance with their bands (``probability``), and the
scores of such probabilities against realised outcomes (``scoring``).

May import: ``models`` (the ``Forecast`` type), ``evaluation`` (the forecast protocol), ``physics``,
``data``, ``io``, ``errors``. Imported only by ``reporting``, ``serving``, ``pipeline`` and the
stages; never the params model or tracking. Encounter data come from ``sim.encounters``, which
the stages hand over as arrays.
"""
