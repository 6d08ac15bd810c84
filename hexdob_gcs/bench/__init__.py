"""Wind-rejection and compute benchmarks: ``hexdob-gcs bench``.

- :mod:`.scenarios` the public suite (``configs/bench/*.toml``) and the setpoint path;
- :mod:`.metrics` the per-run figures from a recorded flight;
- :mod:`.report` the JSON record and the table;
- :mod:`.runs` flying one (scenario, controller, seed) against the SITL in lockstep;
- :mod:`.plots` the thesis's Figs. 6.2, 6.3, 7.2, 7.3 from our runs (matplotlib optional);
- :mod:`.compute` loop timing, CPU and memory against the SITL in real time, and a soak.
"""
