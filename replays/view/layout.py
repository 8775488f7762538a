"""The Rerun view's layout (blueprint) and the recording's properties.

The blueprint: on the left the camera (the target being plucked in cyan,
the frame's other detections dimmed, the tender-leaf mask in magenta with
its outline) over tabs for the attempts table, Table 5 and the event log; on
the right the state lane, the force with its thresholds and the motors, whose
time axes are linked (same range, same zoom) and open on a window around the
time cursor so that short states stay readable; legends sit in the corner the
trace leaves free (the force axis leaves room above the overforce limit).

The properties: the run's metadata (seed, mode, software and log-format
version, ...) under ``run``, the full configuration under ``config`` (one
value per ``section.key``), and the recording's start time, name and the log
file it came from.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

WINDOW_S = 6.0  # seconds either side of the time cursor the linked time axes open on


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        elif isinstance(v, (bool, int, float, str)):
            out[key] = v
        else:
            out[key] = json.dumps(v)
    return out


def send_properties(rec: Any, path: str | Path, meta: dict[str, Any]) -> None:
    """The log's metadata as recording properties; the start time is the
    run's wall-clock start (``epoch_ns``) when the log has one."""
    import rerun as rr

    rec.send_recording_name(Path(path).stem)
    epoch = meta.get("epoch_ns")
    if isinstance(epoch, int) and not isinstance(epoch, bool) and epoch > 0:
        rec.send_recording_start_time_nanos(epoch)
    run = {k: v for k, v in meta.items() if k != "config"}
    run["log_file"] = str(Path(path).name)
    rec.send_property("run", rr.AnyValues(**_flat(run)))
    if isinstance(meta.get("config"), dict):
        rec.send_property("config", rr.AnyValues(**_flat(meta["config"])))


def force_axis_top(meta: dict[str, Any]) -> float | None:
    """Top of the force axis: 1 N above the overforce limit, so the legend in
    the upper corner covers no trace (``None`` without a configuration)."""
    cfg = meta.get("config") if isinstance(meta.get("config"), dict) else {}
    v = (cfg.get("control") or {}).get("overforce_n") if isinstance(cfg.get("control"), dict) else None
    return float(v) + 1.0 if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def blueprint(force_max_n: float | None = None) -> Any:
    """The default layout (see the module's docstring). ``force_max_n``: top
    of the force axis (default: fits the data)."""
    import rerun.blueprint as rrb
    from rerun.blueprint.components import Corner2D, LinkAxis

    window = rrb.TimeRange(start=rrb.TimeRangeBoundary.cursor_relative(seconds=-WINDOW_S),
                           end=rrb.TimeRangeBoundary.cursor_relative(seconds=WINDOW_S))

    def linked() -> Any:
        return rrb.TimeAxis(link=LinkAxis.LinkToGlobal, view_range=window)

    force_axis = rrb.ScalarAxis(range=(-0.5, force_max_n)) if force_max_n else None
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera/image",
                                  name="camera: target (cyan), other detections (grey), leaf mask (magenta)"),
                rrb.Tabs(
                    rrb.DataframeView(origin="attempts/table", name="attempts"),
                    rrb.TextDocumentView(origin="attempts/table5", name="Table 5"),
                    rrb.TextLogView(origin="events", name="events"),
                    rrb.TextLogView(origin="attempts", contents="$origin", name="attempt log"),
                ),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                rrb.StateTimelineView(origin="machine", name="state", time_view=linked()),
                rrb.TimeSeriesView(origin="force", name="force (N)", axis_x=linked(), axis_y=force_axis,
                                   plot_legend=rrb.PlotLegend(Corner2D.LeftTop)),
                rrb.TimeSeriesView(origin="motors", name="motor positions (steps)", axis_x=linked(),
                                   plot_legend=rrb.PlotLegend(Corner2D.LeftTop)),
                row_shares=[1, 3, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="run_time"),
        collapse_panels=True,
    )
