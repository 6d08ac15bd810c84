"""``hexdob-gcs identify``: the inner loop's model from flight logs (readers and command).

The fitting itself is pure and lives in :mod:`hexdob_gcs.control.identify` and
:mod:`hexdob_gcs.control.robust`; this package reads logs (:mod:`.logs`) and runs the
command (:mod:`.cli`).
"""
