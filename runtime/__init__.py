"""teapluck.runtime: the deterministic core.

Events from every driver arrive on one queue, one thread dispatches them in
order to the plucking state machine (:mod:`.machine`), fast signals pass through
small detectors (:mod:`.detectors`), and every boundary is recorded
(:mod:`.recorder`). The clock is injected (:mod:`.clock`).
"""
