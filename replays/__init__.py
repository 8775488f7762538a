"""teapluck.replays: reading run logs back.

:mod:`.logs` streams an MCAP log defensively (truncation, damaged chunks,
newer versions), :mod:`.check` re-executes the logged inputs through the same
machine and reports the first divergence, :mod:`.view` turns a log into
a Rerun recording and :mod:`.viewer` sends it somewhere (127.0.0.1 only;
:mod:`.rrdfile` writes ``--save`` files past the page cache),
:mod:`.summary` tabulates outcomes and phase times, :mod:`.whatif` re-runs
vision and force thresholds with other parameters. :mod:`.cli` is
``teapluck-replay``.
"""
