"""The via-point tuning panel: sliders for every via point, and the balls' predicted flights on every edit.

The paper initialises learning with via points set by hand (no human can demonstrate 8 g movements);
this panel is where that is done. It is a plain class (:class:`TuningPanel`) that works without a kernel:
setting a slider's value updates the policy, the safety report, the predicted flights, the plots and the
meshcat scene at once, so it is tested like any other code and the notebook only calls it.

Parameters and symmetry (:mod:`jugglelib.policy`): the panel always holds the **full** vector (64 numbers),
one slider per number (:mod:`jugglelib.tuning.sliders`, read off the policy's structure). In the default
**symmetric** mode edits go through the paper's reduced view (``full = E @ theta``): editing throw 1 moves
throw 2 to its mirror image and back, the two halves of the cycle keep equal durations, and the entries the
reduced view fixes (via-point velocities, shoulder roll) are locked at 0. The **full** mode edits each
number on its own. A slider is addressed by its place in the pattern: ``panel.spec("throw_1",
"shoulder_pitch")``, ``panel.spec("throw_1->catch_2")`` for a duration.

Everything shown is computed from the current policy:

* the predicted flight of every throw of the stroke and the cycle (:mod:`jugglelib.sim.flight`): arcs,
  apexes and landings in the 3-D view and their figures in a table, coloured by whether the catch error
  lies within the funnel's opening;
* the 3-D view (:mod:`jugglelib.tuning.view`): the arm at the selected via point with the balls where the
  prediction has them, the ball-seat path, a camera framing the workspace or one via point;
* q, qd, qdd over the stroke and two cycles with the limit bands (:mod:`jugglelib.tuning.plots`);
* the exact safety report (:func:`jugglelib.safety.check`) in words.

Simulate runs noisy rollouts (:func:`jugglelib.sim.rollouts`) only for a policy that passes the check and
plays one at real speed, with a time slider; Export video renders the rollout shown to an MP4 or GIF
(:func:`jugglelib.render.export_rollout`). Compare overlays a second pattern (the last one saved, or a
file) in the plots and the view. Undo and redo step through the edits (:mod:`jugglelib.tuning.history`).
Improve (:mod:`jugglelib.tuning.improve`) searches from the current pattern in the background and loads
its result as a candidate that undo takes back; nothing is saved without Save. Save and Load write and read
policy JSON files, never replacing a file unless "overwrite" is ticked.

Thread safety: Improve's thread loads its result and updates its progress while the kernel handles the
sliders; every change of the panel's state and every command to the scene runs under one lock.

The class is assembled from one part per concern: this module holds the editing (slider addresses, the
state, undo and redo, the update after every change, the view, Improve's glue);
:mod:`~jugglelib.tuning.layout` the widgets and their layout, :mod:`~jugglelib.tuning.playback` Simulate
and Export video, :mod:`~jugglelib.tuning.files` Save and Load.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import ipywidgets as widgets
import numpy as np

from jugglelib import policy as pol
from jugglelib import sim, viz
from jugglelib.policy import JugglingPolicy, PolicyError
from jugglelib.safety import Limits, check
from jugglelib.sim.flight import ROOM_AIR, FlightModel, FlightPrediction
from jugglelib.tuning import improve as imp
from jugglelib.tuning.files import PanelFiles
from jugglelib.tuning.history import EditHistory, PanelState
from jugglelib.tuning.layout import (
    FULL,
    LAST_SAVED,
    NO_COMPARE,
    SYMMETRIC,
    PanelLayout,
    flight_table,
)
from jugglelib.tuning.playback import PanelPlayback
from jugglelib.tuning.plots import PatternPlots
from jugglelib.tuning.sliders import SliderSpec, out_of_range, slider_specs
from jugglelib.tuning.view import CAMERAS, VIA_POINTS, PatternView
from jugglelib.validate import InputError, number
from jugglelib.wam import JOINT_NAMES

__all__ = ["DEFAULT_POLICY_DIR", "FULL", "SYMMETRIC", "TuningPanel"]

#: The repository's policy folder (``data/policies``), where the panel saves and loads by default.
DEFAULT_POLICY_DIR = Path(__file__).resolve().parents[2] / "data" / "policies"
_COLOURS = {"ok": None, "involved": "#f0a000", "out": "#d62728"}


class PanelError(InputError):
    """Bad input to the panel (a slider address or value); the message names it and the rule."""


class TuningPanel(PanelLayout, PanelPlayback, PanelFiles):
    """Sliders for every via point, predicted flights, plots, safety report, meshcat view and the buttons.

    ``policy``: the pattern to start from. ``scene``: ``True`` (default) starts a meshcat server for the
    view (closed by :meth:`close`), a :class:`jugglelib.viz.Scene` reuses one, ``None`` computes the view
    offline (nothing is sent; for tests). ``policy_dir``: the folder Save and Load work in. ``n_rollouts``,
    ``seed``, ``max_duration`` (s): defaults of the Simulate controls. ``flights``: predict the balls'
    flights on every edit (the "flights" box). ``improve``: the learning settings of Improve
    (:func:`jugglelib.tuning.improve.improve_config`).

    Display it in a notebook as the last expression of a cell (or ``display(panel.widget)``).
    """

    def __init__(
        self,
        policy: JugglingPolicy,
        *,
        scene: viz.Scene | bool | None = True,
        limits: Limits | None = None,
        policy_dir: str | os.PathLike = DEFAULT_POLICY_DIR,
        n_rollouts: int = 5,
        seed: int = 0,
        max_duration: float = 10.0,
        noise: sim.NoiseModel | None = sim.DEFAULT_NOISE,
        fps: float = 50.0,
        flights: bool = True,
        improve=None,
    ):
        if not isinstance(policy, JugglingPolicy):
            raise TypeError(f"policy must be a JugglingPolicy, got {type(policy).__name__}")
        self.limits = Limits.default() if limits is None else limits
        if not isinstance(self.limits, Limits):
            raise TypeError(f"limits must be a jugglelib.safety.Limits, got {type(self.limits).__name__}")
        self.policy_dir = Path(policy_dir)
        self.noise = noise
        self.fps = number(fps, "fps", above=0, unit="frames per second", error=PanelError)
        self._owns_scene = scene is True
        if scene is True or scene is None or scene is False:
            scene = viz.Scene(sim.load_model(), server=True if scene is True else None)
        if not isinstance(scene, viz.Scene):
            raise TypeError(f"scene must be True, None or a jugglelib.viz.Scene, got {type(scene).__name__}")
        self.scene = scene
        self.view_3d = PatternView(scene)
        self.specs = slider_specs(self.limits)
        self._by_place = {(s.point, s.quantity, s.joint): s for s in self.specs}
        self.plots = PatternPlots(self.limits)
        self.flight_model = FlightModel()
        self.improve_settings = imp.improve_config() if improve is None else improve
        self._lock = threading.RLock()
        self._syncing = False
        self.messages: dict[str, str] = {"file": "", "sim": "", "safety": "", "note": "", "improve": ""}
        self.last_result = None
        self.prediction: FlightPrediction | None = None
        self.compared: JugglingPolicy | None = None
        self.compare_prediction: FlightPrediction | None = None
        self.last_saved: JugglingPolicy | None = None
        self.improver: imp.Improver | None = None
        self._improving = False  # from Improve's start until its result is handled
        self.updates = 0

        self._build_widgets(n_rollouts, seed, max_duration, flights)
        self._set_policy(policy, source="initial policy")

    # ---- addressing sliders by their place in the pattern ---------------------------------------

    def spec(self, point: str, joint: str | None = None, quantity: str | None = None) -> SliderSpec:
        """The slider of a via point's joint (``quantity`` 'position' by default, or 'velocity') or of a
        segment's duration (``point`` a segment such as 'throw_1->catch_2', no joint)."""
        if quantity is None:
            quantity = "position" if joint is not None else "duration"
        found = self._by_place.get((point, quantity, joint))
        if found is None:
            points = (*pol.STROKE_POINTS, *pol.CYCLE_POINTS)
            segments = (*pol.STROKE_SEGMENTS, *pol.CYCLE_SEGMENTS)
            raise PanelError(
                f"no slider for ({point!r}, {joint!r}, {quantity!r}): a via point of {points} with a joint of "
                f"{JOINT_NAMES} ('position' or 'velocity'), or a segment of {segments} (its duration)"
            )
        return found

    def slider(
        self, point: str, joint: str | None = None, quantity: str | None = None
    ) -> widgets.FloatSlider:
        """The widget of :meth:`spec`."""
        return self.sliders[self.spec(point, joint, quantity)]

    # ---- state ----------------------------------------------------------------------------------

    @property
    def symmetric(self) -> bool:
        return self.mode.value == SYMMETRIC

    @property
    def full_vector(self) -> np.ndarray:
        """The 64 numbers the sliders hold (a copy)."""
        return self._full.copy()

    @property
    def policy(self) -> JugglingPolicy | None:
        """The edited policy (None if the sliders do not make a valid one; the reason is in the panel)."""
        return self._policy

    def _state(self, label: str) -> PanelState:
        return PanelState(self._full, self.mode.value, label)

    def _set_policy(self, policy: JugglingPolicy, *, source: str) -> str:
        """Make ``policy`` the edited one (a fresh history); switches to full mode if it is not in the reduced view."""
        with self._lock:
            self._base = policy
            self._full = policy.to_full_vector()
            note = ""
            try:
                policy.to_vector(strict=True)
            except pol.NotInReducedViewError:
                if self.symmetric:
                    note = f"{source} is not mirror-symmetric with zero via-point velocities: switched to full mode"
                    self._set_quietly(self.mode, FULL)
            self._apply_mode()
            self._sync_sliders()
            self.history = EditHistory(self._state(source))
            self.start_info.value = (
                "<span style='color:#555;font-size:12px'>start (fixed by the setup): "
                + ", ".join(f"{j} {v:.3f}" for j, v in zip(JOINT_NAMES, policy.start_position, strict=True))
                + f" rad, held {policy.hold:g} s; ball 1 seated, ball 2 released at t = 0</span>"
            )
            if not self.save_name.value:
                self.save_name.value = f"{policy.name or 'policy'}_tuned.json"
            self._refresh()
            self.set_camera(self.camera.value)
            return note

    def _set_quietly(self, widget, value) -> None:
        self._syncing = True
        try:
            widget.value = value
        finally:
            self._syncing = False

    def _apply_mode(self) -> None:
        """Lock the entries the reduced view fixes (symmetric mode) and hide the velocity sliders there."""
        for spec, slider in self.sliders.items():
            slider.disabled = self.symmetric and spec.column is None
        display = "none" if self.symmetric else None
        for slider in self._velocity_sliders:
            slider.layout.display = display

    def _sync_sliders(self) -> None:
        """Move every slider to the full vector (extending a range that a loaded value lies outside)."""
        self._syncing = True
        try:
            for spec, slider in self.sliders.items():
                value = float(self._full[spec.index])
                if value < slider.min:
                    slider.min = value
                if value > slider.max:
                    slider.max = value
                if slider.value != value:
                    slider.value = value
        finally:
            self._syncing = False

    def _on_slider(self, spec: SliderSpec):
        def handler(change) -> None:
            if self._syncing:
                return
            self.edit(spec, float(change["new"]))

        return handler

    def edit(self, spec: SliderSpec, value: float) -> None:
        """Set one entry (a :class:`SliderSpec`, e.g. ``panel.spec("throw_1", "shoulder_pitch")``) and update all.

        In symmetric mode the edit goes through the reduced view: its mirror partner follows and an entry
        the view fixes cannot change (the slider is put back, with a message). Never clamped: a value
        outside the slider's range is kept, shown and refused by the safety check.
        """
        if not isinstance(spec, SliderSpec):
            raise PanelError(f"edit takes a SliderSpec (panel.spec(...)), got {type(spec).__name__}")
        value = number(value, spec.name, unit=spec.unit, error=PanelError)
        with self._lock:
            full = self._full.copy()
            if self.symmetric:
                if spec.column is None:
                    self._sync_sliders()
                    self._say(
                        "note",
                        [f"{spec.name} is fixed in symmetric mode; switch to full mode to edit it"],
                        "#b35900",
                    )
                    return
                theta = pol.reduce(full, strict=False)
                theta[spec.column] = spec.sign * value
                full = pol.expand(theta)
            else:
                full[spec.index] = value
            self._full = full
            self._sync_sliders()
            self.history.push(self._state(f"edit {spec.name}"), tag=spec.index)
            if spec.point in VIA_POINTS and spec.point != self.via_point.value:
                self.via_point.value = spec.point  # observed: refreshes
            else:
                self._refresh()

    def _on_mode(self, change) -> None:
        if self._syncing:
            return
        with self._lock:
            message = ""
            if self.symmetric:
                projected = pol.expand(pol.reduce(self._full, strict=False))
                if not np.array_equal(projected, self._full):
                    changed = np.flatnonzero(projected != self._full)
                    message = (
                        f"symmetric mode: {changed.size} entries were set from their mirror partners or to 0 "
                        "(throw 2 and catch 1 mirror throw 1 and catch 2, via-point velocities and shoulder roll 0, "
                        "the second half of the cycle takes the first half's durations)"
                    )
                    self._full = projected
            self._apply_mode()
            self._sync_sliders()
            self.history.push(self._state(f"mode {self.mode.value}"))
            self._refresh()
            if message:
                self._say("note", [message], "#b35900")

    # ---- undo and redo --------------------------------------------------------------------------

    def undo(self) -> bool:
        """Back to the state before the last edit (a whole drag of one slider is one edit); False at the start."""
        with self._lock:
            return self._restore(self.history.undo())

    def redo(self) -> bool:
        """Forward again after :meth:`undo`; False when there is nothing to redo."""
        with self._lock:
            return self._restore(self.history.redo())

    def _restore(self, state: PanelState | None) -> bool:
        if state is None:
            return False
        self._full = np.array(state.full)
        if state.mode != self.mode.value:
            self._set_quietly(self.mode, state.mode)
            self._apply_mode()
        self._sync_sliders()
        self._refresh()
        return True

    # ---- the update after every change ----------------------------------------------------------

    def _refresh(self) -> None:
        with self._lock:
            self.undo_button.disabled = not self.history.can_undo
            self.redo_button.disabled = not self.history.can_redo
            self.undo_button.tooltip = f"undo: {self.history.current.label}" if self.history.can_undo else ""
            try:
                self._policy = self._base.from_full_vector(self._full)
            except PolicyError as exc:
                self._policy, self.report, self.prediction = None, None, None
                self._say("safety", [f"INVALID: {exc}"], "#d62728")
                self._update_simulate_button()
                return
            self.report = check(self._policy, self.limits, raise_on_violation=False)
            self._mark_sliders()
            self._show_report()
            self.prediction = self._predict(self._policy)
            self.flight_list.value = flight_table(self.prediction)
            self.view_3d.show(
                self._policy,
                self.via_point.value,
                self.prediction,
                compare=self.compared,
                compare_prediction=self.compare_prediction,
            )
            self.plots.update(self._policy, self.report)
            self.plot.value = self.plots.encode()
            self._update_simulate_button()
            self.updates += 1

    def _predict(self, policy: JugglingPolicy) -> FlightPrediction | None:
        if not self.flights_box.value:
            return None
        return self.flight_model.predict(policy, drag=ROOM_AIR if self.drag_box.value else None)

    def slider_state(self, spec: SliderSpec) -> str:
        """'out' (the value breaks a limit by itself), 'involved' (in a violated segment) or 'ok'."""
        return self._slider_states[spec]

    def _mark_sliders(self) -> None:
        involved = set()
        for v in self.report.violations:
            ends = v.segment.split("->") if "->" in v.segment else []
            for spec in self.specs:
                if spec.quantity == "duration" and spec.point == v.segment:  # a longer segment may fix it
                    involved.add(spec)
                elif spec.joint == v.joint and spec.point in ends:
                    involved.add(spec)
        self._slider_states = {}
        for spec, slider in self.sliders.items():
            reason = out_of_range(spec, float(self._full[spec.index]), self.limits)
            state = "out" if reason else "involved" if spec in involved else "ok"
            self._slider_states[spec] = state
            if slider.style.handle_color != _COLOURS[state]:
                slider.style.handle_color = _COLOURS[state]
            tooltip = spec.name + (
                f": {reason}" if reason else ": in a violated segment" if state == "involved" else ""
            )
            if slider.tooltip != tooltip:
                slider.tooltip = tooltip

    def _show_report(self) -> None:
        if self.report.ok:
            self._say("safety", [self.report.describe()], "#1a7f37")
            return
        lines = self.report.describe().splitlines()
        out = [f"{spec.name}: {reason}" for spec, reason in self._out_reasons()]
        if out:
            lines += ["out-of-range sliders (red):", *(f"- {line}" for line in out)]
        self._say(
            "safety", lines + ["Simulate and Improve are blocked until the pattern is safe."], "#d62728"
        )

    def _out_reasons(self):
        for spec in self.specs:
            reason = out_of_range(spec, float(self._full[spec.index]), self.limits)
            if reason:
                yield spec, reason

    def _safe(self) -> bool:
        return self._policy is not None and self.report is not None and self.report.ok

    def _update_simulate_button(self) -> None:
        safe = self._safe()
        self.simulate_button.disabled = not safe
        self.simulate_button.description = "Simulate" if safe else "Simulate (blocked: unsafe)"
        self.simulate_button.button_style = "success" if safe else "danger"
        self.improve_button.disabled = not safe or self._improving

    # ---- the view -------------------------------------------------------------------------------

    def set_camera(self, preset: str) -> None:
        """Aim the 3-D view: 'workspace' (the arm, the seat path, the arcs, the launcher) or a via point."""
        with self._lock:
            if preset not in CAMERAS:
                raise PanelError(f"camera preset must be one of {CAMERAS}, got {preset!r}")
            if self.camera.value != preset:
                self._set_quietly(self.camera, preset)
            if self._policy is not None:
                self.view_3d.set_camera(self._policy, preset, self.prediction)

    def scene_qpos(self, point: str) -> tuple[np.ndarray, tuple[str, ...]]:
        """qpos of the view at a via point and the bodies hidden there (:meth:`PatternView.scene_qpos`)."""
        return self.view_3d.scene_qpos(self._policy, point, self.prediction)

    def _on_compare(self) -> None:
        if self._syncing:
            return
        with self._lock:
            choice = self.compare.value
            other = None
            if choice == LAST_SAVED:
                other = self.last_saved
                if other is None:
                    self._say("file", ["compare: nothing saved yet in this panel"], "#b35900")
            elif choice != NO_COMPARE:
                try:
                    other = JugglingPolicy.load(self.policy_dir / choice)
                except PolicyError as exc:
                    self._say("file", [f"compare: {exc}"], "#d62728")
            self.compare_with(other)

    def compare_with(self, other: JugglingPolicy | None) -> None:
        """Overlay ``other`` (its reference in the plots, its seat path and flights in the view); None: off."""
        with self._lock:
            self.compared = other
            self.compare_prediction = self._predict(other) if other is not None else None
            self.plots.compare(other)
            self._refresh()

    # ---- Improve --------------------------------------------------------------------------------

    def improve(self) -> imp.Improver | None:
        """Start Improve from the current pattern in the background (None if it cannot start; the panel
        says why). Its result is loaded as a candidate when it finishes; undo returns to this pattern."""
        with self._lock:
            if self._improving:
                self._say("improve", ["Improve is already running"], "#b35900")
                return None
            if not self._safe():
                self._say("improve", ["not started: the pattern is unsafe or invalid"], "#d62728")
                return None
            start = self._policy
            if self._base.cov is not None:
                try:
                    start = start.with_gaussian(start.to_vector(strict=True), self._base.cov)
                except pol.NotInReducedViewError:
                    pass
            try:
                improver = imp.Improver(
                    start,
                    self.improve_settings,
                    on_progress=self._on_improve_progress,
                    on_done=self._on_improve_done,
                )
            except imp.ImproveError as exc:
                self._say("improve", [f"not started: {exc}"], "#d62728")
                return None
            self.improver, self._improving = improver, True
            self.progress.max = float(self.improve_settings.episodes)
            self.progress.value = 0.0
            self.progress.bar_style = "info"
            self.cancel_button.disabled = False
            self.improve_button.disabled = True
            budget = self.improve_settings.episodes * self.improve_settings.rollouts
            self._say("improve", [f"running: eREPS, {budget} rollouts from the current pattern"], "#222")
            return improver.start_thread()

    def cancel_improve(self) -> None:
        """Stop a running Improve after its current episode (nothing is loaded)."""
        if self.improver is not None:
            self.improver.cancel()
            self._say("improve", ["cancelling after the running episode ..."], "#b35900")

    def _on_improve_progress(self, progress: imp.ImproveProgress) -> None:
        self.progress.value = float(progress.episode)
        self.progress.description = f"{progress.best:.2f} s"
        if progress.state == "running":
            self._say("improve", [imp.describe(progress)], "#222")

    def _on_improve_done(self, improver: imp.Improver) -> None:
        with self._lock:
            self._improving = False
            self.cancel_button.disabled = True
            progress = improver.progress
            lines = [imp.describe(progress)]
            if improver.result is not None:
                self._full = improver.result.to_full_vector()
                self._sync_sliders()
                self.history.push(self._state("Improve result"))
                self.history.seal()
                lines.append("loaded as a candidate (not saved): undo returns to the pattern before Improve")
                self.progress.bar_style = "success"
                self._refresh()
            else:
                self.progress.bar_style = "warning" if progress.state == "cancelled" else "danger"
                self._update_simulate_button()
            colour = {"done": "#1a7f37", "cancelled": "#b35900"}.get(progress.state, "#d62728")
            self._say("improve", lines, colour)

    # ---- construction from a file -----------------------------------------------------------

    @classmethod
    def from_file(cls, path: str | os.PathLike, **options) -> TuningPanel:
        """A panel on the policy in ``path`` (see :class:`TuningPanel` for the options)."""
        return cls(JugglingPolicy.load(path), **options)

    # ---- lifetime -------------------------------------------------------------------------------

    def close(self) -> None:
        """Cancel a running Improve, and close the meshcat view if the panel started it."""
        if self.improver is not None and self.improver.running:
            self.improver.cancel()
            self.improver.wait()
        if self._owns_scene:
            self.scene.close()

    def __enter__(self) -> TuningPanel:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
