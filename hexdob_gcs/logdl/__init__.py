"""The vehicle's own logs: list and fetch them over MAVLink (``hexdob-gcs log download``).

:mod:`.core` is the sans-IO transfer (entries, ranges, gaps, retries), :mod:`.partfile`
the resumable ``.part`` on disk, :mod:`.mavlink` the asyncio shell on the app's link,
:mod:`.progress` sizes in words (the bar is :mod:`hexdob_gcs.progress`). See ``docs/logs.md``.
"""
