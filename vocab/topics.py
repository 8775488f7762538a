"""The log's topics: which channel each input kind and output goes on
(``docs/log-format.md``). Plain names, so the recorder and the schemas can
both use them."""
from __future__ import annotations

INPUT_TOPICS = {
    "force": "/finger/force",
    "motors": "/finger/motors",
    "detections": "/vision/detections",
}
DEFAULT_INPUT_TOPIC = "/core/input"
OUTPUT_TOPICS = {
    "transition": "/machine/transition",
    "command": "/finger/command",
    "detector": "/core/detector",
    "positioner": "/positioner/command",
    "attempt": "/machine/attempt",
    "error": "/core/error",
}
IMAGE_TOPIC = "/camera/image"
SUMMARY_TOPIC = "/run/summary"
METADATA_NAME = "teapluck"


def input_topic(kind: str) -> str:
    return INPUT_TOPICS.get(kind, DEFAULT_INPUT_TOPIC)
