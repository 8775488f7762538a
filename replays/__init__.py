"""teapluck.replays: reading run logs back.

:mod:`.logfile` streams an MCAP log (tolerating truncation), :mod:`.check`
re-executes the logged inputs through the same machine and reports the first
divergence, :mod:`.rerun_view` turns a log into a Rerun recording.
"""
