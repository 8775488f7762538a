"""How the view looks: a colour per machine state and per attempt
outcome, the mask's colours, and the state lane's labels read from the
machine's own structure."""
from __future__ import annotations

import zlib
from typing import Any, Iterable

STATE_COLOURS = {
    "idle": 0x9E9E9EFF, "cycle_detect": 0x42A5F5FF, "cycle_approach": 0x26C6DAFF,
    "cycle_clamp": 0xFFA726FF, "cycle_pull": 0xAB47BCFF, "cycle_open": 0x66BB6AFF,
    "cycle_reset": 0x8D6E63FF, "fault": 0xEF5350FF, "stopped": 0x616161FF,
}
OUTCOME_COLOURS = {"success": 0x43A047FF, "clamp_broken": 0xE53935FF, "slipping": 0xFB8C00FF,
                   "incomplete": 0xFDD835FF, "no_target": 0x9E9E9EFF, "fault": 0xB71C1CFF}
MASK_FILL = (255, 0, 255, 70)  # magenta: contrasts with green foliage and with the cyan target
MASK_OUTLINE = (255, 0, 255, 255)


def state_colour(state: str) -> int:
    """A fixed colour per state; states this table does not know (new fault
    states, say) get their family's colour (``fault_*`` red) or a stable
    colour from their name."""
    if state in STATE_COLOURS:
        return STATE_COLOURS[state]
    if state.startswith("fault"):
        shade = zlib.crc32(state.encode()) % 64
        return ((0xC0 + shade // 2) << 24) | ((0x30 + shade) << 16) | (0x30 << 8) | 0xFF
    h = zlib.crc32(state.encode())
    return ((0x40 + h % 0xA0) << 24) | ((0x40 + (h >> 8) % 0xA0) << 16) | ((0x40 + (h >> 16) % 0xA0) << 8) | 0xFF


def machine_states() -> list[str]:
    """Every state of the current machine, as transition records name them
    (``parent_child``), read from its structure -- not a copied list."""
    try:
        from teapluck.runtime.machine import STATES
    except ImportError:  # pragma: no cover
        return list(STATE_COLOURS)
    out: list[str] = []

    def walk(items: Iterable[Any], prefix: str) -> None:
        for s in items:
            if isinstance(s, str):
                out.append(prefix + s)
            elif isinstance(s, dict):
                name = prefix + str(s.get("name"))
                out.append(name)
                walk(s.get("children", []), name + "_")
    walk(STATES, "")
    return out


def state_configuration(states: Iterable[str]) -> Any:
    import rerun as rr

    vals = list(dict.fromkeys(states))
    return rr.StateConfiguration(values=vals, labels=[s.replace("cycle_", "") for s in vals],
                                 colors=[state_colour(s) for s in vals])


def media_type(fmt: str) -> str:
    """The MIME type of a logged frame format (``jpeg``, ``png``)."""
    return {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}.get(fmt.lower(), f"image/{fmt}")
