"""Sweeps and tuning at scale: many in-process flights on dask.distributed.

- :mod:`.spec`: the TOML spec (axes over controller, airframe model and plant parameters,
  scenarios, seeds) and its expansion into :class:`~.spec.Flight` objects, each keyed by
  a stable hash of everything that determines it;
- :mod:`.runner`: the Dask layer (local cluster or ``--scheduler``), progress, resume;
- :mod:`.store`: the JSON-lines results file;
- :mod:`.report`: summary tables and the τ × delay map with the stability bound;
- :mod:`.cli` (``hexdob-gcs sweep``) and :mod:`.tune` (``hexdob-gcs tune``).

A single flight is a plain call of :func:`hexdob_gcs.bench.engine.fly_inprocess`.
"""
