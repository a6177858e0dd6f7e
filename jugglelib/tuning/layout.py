"""The tuning panel's widgets: their layout, the message areas, and the flight table.

:class:`PanelLayout` builds every widget of :class:`jugglelib.tuning.TuningPanel` and arranges them; the
panel's other parts (:mod:`~jugglelib.tuning.panel` the editing, :mod:`~jugglelib.tuning.playback`
Simulate and Export, :mod:`~jugglelib.tuning.files` Save and Load) connect to them.
"""

from __future__ import annotations

import html

import ipywidgets as widgets

from jugglelib import policy as pol
from jugglelib.sim.flight import FlightPrediction
from jugglelib.tuning.plots import PatternPlots
from jugglelib.tuning.sliders import SliderSpec
from jugglelib.tuning.view import CAMERAS, VIA_POINTS

SYMMETRIC, FULL = "symmetric (21)", "full (64)"
NO_COMPARE, LAST_SAVED = "(none)", "(last saved)"

_VERDICT_HTML = {"in": "#1a7f37", "rim": "#9a7d00", "out": "#b0007a", "no release": "#b0007a"}


def _html_lines(lines, colour: str) -> str:
    body = "<br>".join(html.escape(line) for line in lines)
    return (
        f'<div style="color:{colour};font-family:monospace;font-size:12px;white-space:pre-wrap">{body}</div>'
    )


def flight_table(prediction: FlightPrediction | None) -> str:
    """The predicted flights as an HTML table, each row coloured by its verdict."""
    if prediction is None:
        return "<div style='color:#777;font-size:12px'>predicted flights off</div>"
    head = ("throw", "release s", "apex m", "flight s", "catch error mm", "ms", "")
    rows = []
    for f in prediction.flights:
        label = f"{f.throw.part} {f.throw.ball_name.replace('_', ' ')}"
        if not f.released:
            cells = (label, "", "", "", "", "", "no release")
        elif f.landing is None:
            cells = (label, f"{f.release_time:.3f}", f"{f.apex[2]:.2f}", "", "", "", "out")
        else:
            cells = (
                label,
                f"{f.release_time:.3f}",
                f"{f.apex[2]:.2f}",
                f"{f.flight_time:.3f}",
                f"{f.catch_error * 1000:.0f}",
                f"{f.catch_delay * 1000:+.0f}",
                f.verdict,
            )
        colour = _VERDICT_HTML[f.verdict]
        rows.append(
            f"<tr style='color:{colour}'>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>"
        )
    header = "<tr>" + "".join(f"<th style='text-align:left'>{h}</th>" for h in head) + "</tr>"
    return (
        "<table style='font-family:monospace;font-size:12px;border-spacing:8px 0'>"
        + header
        + "".join(rows)
        + "</table>"
    )


class PanelLayout:
    """The widgets of the tuning panel (a part of :class:`jugglelib.tuning.TuningPanel`)."""

    # ---- widgets --------------------------------------------------------------------------------

    def _build_widgets(self, n_rollouts: int, seed: int, max_duration: float, flights: bool) -> None:
        W = widgets
        self.sliders: dict[SliderSpec, widgets.FloatSlider] = {}
        for spec in self.specs:
            label = spec.joint if spec.joint is not None else spec.point
            slider = W.FloatSlider(
                value=min(max(0.0, spec.lower), spec.upper) if spec.quantity != "duration" else 0.1,
                min=spec.lower,
                max=spec.upper,
                step=spec.step,
                description=label if spec.quantity != "velocity" else f"{label} qd",
                readout_format=".3f",
                continuous_update=True,
                style={"description_width": "120px"},
                layout=W.Layout(width="98%"),
                tooltip=spec.name,
            )
            slider.observe(self._on_slider(spec), names="value")
            self.sliders[spec] = slider

        def box(title: str, children) -> widgets.VBox:
            return W.VBox(
                [W.HTML(title), *children],
                layout=W.Layout(border="1px solid #ddd", padding="2px", margin="2px"),
            )

        def point_box(point: str) -> widgets.VBox:
            mine = [s for s in self.specs if s.point == point]
            ordered = [s for s in mine if s.quantity == "position"] + [
                s for s in mine if s.quantity == "velocity"
            ]
            title = f"<b>{point}</b> <span style='color:#777'>(rad; qd rad/s)</span>"
            return box(title, [self.sliders[s] for s in ordered])

        def part_tab(points, segments) -> widgets.VBox:
            durations = [
                self.sliders[s] for s in self.specs if s.quantity == "duration" and s.point in segments
            ]
            grid = W.GridBox([point_box(p) for p in points], layout=W.Layout(grid_template_columns="50% 50%"))
            return W.VBox([grid, box("<b>durations</b> <span style='color:#777'>(s)</span>", durations)])

        self._velocity_sliders = [self.sliders[s] for s in self.specs if s.quantity == "velocity"]
        self.tabs = W.Tab(
            children=[
                part_tab(pol.CYCLE_POINTS, pol.CYCLE_SEGMENTS),
                part_tab(pol.STROKE_POINTS, pol.STROKE_SEGMENTS),
            ]
        )
        self.tabs.set_title(0, "cycle: throw 1, catch 2, throw 2, catch 1")
        self.tabs.set_title(1, "stroke")

        self.mode = W.ToggleButtons(options=[SYMMETRIC, FULL], value=SYMMETRIC, description="edit")
        self.mode.observe(self._on_mode, names="value")
        self.undo_button = W.Button(
            description="undo", icon="undo", disabled=True, layout=W.Layout(width="90px")
        )
        self.redo_button = W.Button(
            description="redo", icon="repeat", disabled=True, layout=W.Layout(width="90px")
        )
        self.undo_button.on_click(lambda _: self.undo())
        self.redo_button.on_click(lambda _: self.redo())
        self.via_point = W.ToggleButtons(options=list(VIA_POINTS), value="start", description="show")
        self.via_point.style.button_width = "72px"
        self.via_point.observe(lambda change: self._refresh(), names="value")
        self.camera = W.Dropdown(options=list(CAMERAS), value="workspace", description="camera")
        self.camera.observe(lambda change: self.set_camera(change["new"]), names="value")
        self.flights_box = W.Checkbox(value=bool(flights), description="predicted flights")
        self.drag_box = W.Checkbox(value=False, description="air drag")
        for checkbox in (self.flights_box, self.drag_box):
            checkbox.observe(lambda change: self._refresh(), names="value")
        self.compare = W.Dropdown(options=[NO_COMPARE, LAST_SAVED], value=NO_COMPARE, description="compare")
        self.compare.observe(lambda change: self._on_compare(), names="value")
        self.start_info = W.HTML()
        self.note = W.HTML()

        self.view = W.HTML(self.scene.iframe(height=430), layout=W.Layout(width="100%"))
        self.plot = W.Image(format=PatternPlots.FORMAT, layout=W.Layout(width="100%"))
        self.safety = W.HTML()
        self.flight_list = W.HTML()

        self.simulate_button = W.Button(description="Simulate", button_style="success", icon="play")
        self.simulate_button.on_click(lambda _: self.simulate())
        self.n_rollouts = W.BoundedIntText(
            value=n_rollouts, min=1, max=100, description="rollouts", layout=W.Layout(width="160px")
        )
        self.seed = W.IntText(value=seed, description="seed", layout=W.Layout(width="160px"))
        self.max_duration = W.BoundedFloatText(
            value=max_duration,
            min=0.1,
            max=120.0,
            step=0.1,
            description="max s",
            layout=W.Layout(width="160px"),
        )
        self.replay = W.Dropdown(options=[], description="replay", layout=W.Layout(width="180px"))
        self.replay.observe(self._on_replay, names="value")
        self.time = W.FloatSlider(
            value=0.0, min=0.0, max=1.0, step=1.0 / self.fps, description="t [s]", readout_format=".2f",
            disabled=True, continuous_update=True, layout=W.Layout(width="420px"),
        )  # fmt: skip
        self.time.observe(self._on_time, names="value")
        self.play_button = W.Button(description="play from t", icon="play", disabled=True)
        self.play_button.on_click(lambda _: self.play(int(self.replay.value or 0), start=self.time.value))
        self.sim_report = W.HTML()
        self.video_name = W.Text(value="rollout.mp4", description="video", layout=W.Layout(width="320px"))
        self.export_button = W.Button(description="Export video", icon="film", disabled=True)
        self.export_button.on_click(lambda _: self.export())

        self.improve_button = W.Button(description="Improve", icon="magic", button_style="info")
        self.improve_button.on_click(lambda _: self.improve())
        self.cancel_button = W.Button(description="cancel", icon="stop", disabled=True)
        self.cancel_button.on_click(lambda _: self.cancel_improve())
        self.progress = W.FloatProgress(value=0.0, min=0.0, max=1.0, description="Improve", bar_style="info")
        self.improve_status = W.HTML()

        self.files = W.Dropdown(options=[], description="file", layout=W.Layout(width="320px"))
        self.load_button = W.Button(description="Load", icon="folder-open")
        self.load_button.on_click(lambda _: self.load(self.files.value) if self.files.value else None)
        self.refresh_button = W.Button(
            description="", icon="refresh", layout=W.Layout(width="40px"), tooltip="rescan the folder"
        )
        self.refresh_button.on_click(lambda _: self._scan_files())
        self.save_name = W.Text(description="save as", layout=W.Layout(width="320px"))
        self.overwrite = W.Checkbox(value=False, description="overwrite an existing file")
        self.save_button = W.Button(description="Save", icon="save")
        self.save_button.on_click(lambda _: self.save())
        self.file_status = W.HTML()
        self._scan_files()

        beside = W.VBox(
            [self.flight_list, self.start_info, self.safety],
            layout=W.Layout(width="50%", padding="0 0 0 8px"),
        )
        self.widget = W.VBox(
            [
                W.HBox([self.mode, self.undo_button, self.redo_button, self.note]),
                W.HBox([self.via_point]),
                self.tabs,
                W.HBox([self.camera, self.flights_box, self.drag_box, self.compare]),
                W.HBox([W.Box([self.view], layout=W.Layout(width="50%")), beside]),
                self.plot,
                W.HBox([self.simulate_button, self.n_rollouts, self.seed, self.max_duration, self.replay]),
                W.HBox([self.time, self.play_button]),
                self.sim_report,
                W.HBox([self.video_name, self.export_button]),
                W.HBox([self.improve_button, self.cancel_button, self.progress]),
                self.improve_status,
                W.HBox([self.files, self.load_button, self.refresh_button]),
                W.HBox([self.save_name, self.overwrite, self.save_button]),
                self.file_status,
            ]
        )

    def _say(self, kind: str, lines, colour: str) -> None:
        """Show ``lines`` in the panel's "file", "sim", "safety", "note" or "improve" area (and :attr:`messages`)."""
        lines = list(lines)
        self.messages[kind] = "\n".join(lines)
        area = {
            "file": self.file_status,
            "sim": self.sim_report,
            "safety": self.safety,
            "note": self.note,
            "improve": self.improve_status,
        }[kind]
        area.value = _html_lines(lines, colour)

    def _repr_mimebundle_(self, **kwargs):
        return self.widget._repr_mimebundle_(**kwargs)
