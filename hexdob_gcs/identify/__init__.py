"""Identification of the inner loop from flight logs: a library.

``hexdob-gcs identify`` (:mod:`hexdob_gcs.cli.identify`), ``fly --identify`` and the
console (:mod:`hexdob_gcs.flight.autoid`) and ``hexdob-gcs analyze``
(:mod:`hexdob_gcs.cli.analyze`) all call it; the commands only parse options and print.

- :mod:`.logs`: the readers (``.tlog``, ``.ulg``, dataflash ``.bin``), attitude command
  and response on the vehicle's clock;
- :mod:`.pipeline`: logs in, the identify result out (:func:`.pipeline.identify_logs`);
- :mod:`.result`: that result as plain data (schema ``hexdob-identify/1``) and back;
- :mod:`.recommend`: the τ each fit allows, one model, delay and τ for the controller;
- :mod:`.snippet`: the ``[controller]`` TOML snippet, and reading it back.

The fitting itself is pure and lives in :mod:`hexdob_gcs.control.identify` (resampling,
excitation, fits, selection, bootstrap, frequency response) and
:mod:`hexdob_gcs.control.robust` (τ from Δ).
"""
