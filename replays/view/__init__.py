"""A run log as a Rerun recording (``teapluck-replay``'s view).

:func:`log_to_rerun` (:mod:`.convert`) streams a log into a recording
stream; the entity layout it writes is in :mod:`.convert`'s docstring. The
package's modules, one thing each: :mod:`.convert` (the loop over the log),
:mod:`.columns` (scalar, text and detection rows), :mod:`.bulk` (force and
motor samples in bulk), :mod:`.images` (frames and the waits for Rerun's
sink), :mod:`.masks` (segmentation masks on a worker), :mod:`.attempts`
(the chosen target and the attempt tables), :mod:`.layout` (blueprint and
recording properties), :mod:`.style` (colours and state labels) and
:mod:`.tuning` (interpreter and allocator settings while converting).
"""
from teapluck.replays.view.convert import ConvertStats, log_to_rerun
from teapluck.replays.view.images import FooterIndex
from teapluck.replays.view.layout import blueprint
from teapluck.replays.view.style import machine_states, state_colour

__all__ = ["ConvertStats", "FooterIndex", "blueprint", "log_to_rerun", "machine_states", "state_colour"]
