"""The via-point tuning panel and its parts.

=============================================  ===============================================================
:class:`~jugglelib.tuning.panel.TuningPanel`    the panel: editing, state, undo/redo, the view, Improve's glue
:mod:`jugglelib.tuning.layout`                 its widgets, their layout, the message areas, the flight table
:mod:`jugglelib.tuning.playback`               its Simulate and Export video
:mod:`jugglelib.tuning.files`                  its Save and Load
:mod:`jugglelib.tuning.sliders`                what each slider edits, from the policy's structure
:mod:`jugglelib.tuning.view`                   the 3-D view: arm, balls, seat path, flight arcs, cameras
:mod:`jugglelib.tuning.plots`                  q, qd, qdd with the limit bands (and a pattern to compare)
:mod:`jugglelib.tuning.history`                undo and redo
:mod:`jugglelib.tuning.improve`                Improve: eREPS from the current pattern, in a thread
=============================================  ===============================================================

The flight prediction itself is :mod:`jugglelib.sim.flight` (no widgets: the tests and the benchmark use it
directly).
"""

from jugglelib.tuning.layout import FULL, SYMMETRIC, flight_table
from jugglelib.tuning.panel import DEFAULT_POLICY_DIR, PanelError, TuningPanel
from jugglelib.tuning.plots import PatternPlots
from jugglelib.tuning.sliders import SliderSpec, out_of_range, slider_specs
from jugglelib.tuning.view import VIA_POINTS, PatternView

__all__ = [
    "DEFAULT_POLICY_DIR",
    "FULL",
    "SYMMETRIC",
    "VIA_POINTS",
    "PanelError",
    "PatternPlots",
    "PatternView",
    "SliderSpec",
    "TuningPanel",
    "flight_table",
    "out_of_range",
    "slider_specs",
]
