"""The vision stage's output type, shared with the runtime and the log.

A :class:`Target` is what the machine sees of a tender shoot: it never sees
pixels. Coordinates are image pixels (x right, y down) of the frame the target
was found in.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class Target:
    """One detected tender shoot.

    ``box`` is (x, y, width, height); ``centroid`` and ``picking_point`` are
    (x, y). The picking point is where the stem just below the shoot would be
    gripped (see :mod:`teapluck.vision.detect` for how it is estimated).
    """

    box: tuple[int, int, int, int]
    area: int
    centroid: tuple[float, float]
    picking_point: tuple[float, float]
    confidence: float

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["box"] = list(self.box)
        d["centroid"] = list(self.centroid)
        d["picking_point"] = list(self.picking_point)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Target":
        return cls(
            box=tuple(int(v) for v in d["box"]),  # type: ignore[arg-type]
            area=int(d["area"]),
            centroid=(float(d["centroid"][0]), float(d["centroid"][1])),
            picking_point=(float(d["picking_point"][0]), float(d["picking_point"][1])),
            confidence=float(d["confidence"]),
        )
