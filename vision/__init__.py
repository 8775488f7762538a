"""teapluck.vision: tender-leaf identification.

The vision stage is a pure function of (frame, parameters) -> targets:
:mod:`.segment` (the paper's colour rule, Eq. 1/4), :mod:`.detect`
(connected components -> :class:`~.targets.Target`), :mod:`.stage` (the
configured pipeline the runtime calls).
"""
