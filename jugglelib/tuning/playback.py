"""The tuning panel's Simulate and Export video: noisy rollouts of the current pattern, played in the view.

A part of :class:`jugglelib.tuning.TuningPanel` (:class:`PanelPlayback`): it simulates only a pattern that
passes the safety check, plays a rollout at real speed with a time slider, and renders the rollout shown to
an MP4 or GIF (:func:`jugglelib.render.export_rollout`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from jugglelib import render, sim


class PanelPlayback:
    """Simulate, play and export (a part of :class:`jugglelib.tuning.TuningPanel`)."""

    # ---- simulation -----------------------------------------------------------------------------

    def simulate(self):
        """Run the noisy rollouts of the Simulate controls and play the first; None if not run.

        The policy must pass the safety check: an unsafe (or invalid) one is not simulated and the panel
        says why. Returns the :class:`jugglelib.sim.RolloutResult`.
        """
        with self._lock:
            if not self._safe():
                reason = "invalid pattern" if self._policy is None else self.report.describe()
                self._say("sim", ["not simulated: the pattern is unsafe", *reason.splitlines()], "#d62728")
                return None
            policy = self._policy
        n, seed, duration = int(self.n_rollouts.value), int(self.seed.value), float(self.max_duration.value)
        try:
            result = sim.rollouts(policy, n, seed=seed, noise=self.noise, max_duration=duration, record=True)
        except (sim.RolloutInputError, sim.SimulationError, ValueError) as exc:
            self._say("sim", [f"simulation failed: {exc}"], "#d62728")
            return None
        with self._lock:
            self.last_result = result
            lines = [
                f"{n} noisy rollout(s), seed {seed}, cap {result.max_duration:g} s: mean juggling time "
                f"{result.durations.mean():.2f} s, {int(result.success.sum())} of {n} reached the cap"
            ]
            lines += [
                f"rollout {i}: juggled {d:.2f} s, {int(c)} catch(es)"
                for i, (d, c) in enumerate(zip(result.durations, result.catches, strict=True))
            ]
            self._say("sim", lines, "#222")
            self._syncing = True
            try:
                self.replay.options = [
                    (f"rollout {i} ({d:.2f} s)", i) for i, d in enumerate(result.durations)
                ]
                self.replay.value = 0
            finally:
                self._syncing = False
            self.export_button.disabled = False
            self.play(0)
        return result

    def _recorded_end(self, rollout: int) -> float:
        """The time (s) of the last recorded step of a rollout."""
        valid = np.isfinite(self.last_result.recording.arm_q[rollout, :, 0])
        return float(self.last_result.recording.time[np.flatnonzero(valid)[-1]])

    def play(self, rollout: int = 0, *, start: float = 0.0) -> dict:
        """Animate rollout ``rollout`` of the last simulation from ``start`` (s) at real speed."""
        if self.last_result is None:
            raise RuntimeError("nothing simulated yet: press Simulate first")
        with self._lock:
            self._syncing = True
            try:
                self.time.max = max(self._recorded_end(rollout), self.time.step)
                self.time.value = min(max(float(start), 0.0), self.time.max)
                self.time.disabled = self.play_button.disabled = False
            finally:
                self._syncing = False
            return self.scene.animate(
                self.last_result.recording, rollout, fps=self.fps, start=self.time.value
            )

    def export(self, path: str | os.PathLike | None = None, **options) -> Path | None:
        """Render the rollout shown (the replay choice) of the last simulation to ``path`` (default: the
        "video" box), MP4 or GIF by its suffix; ``options`` go to :func:`jugglelib.render.export_rollout`.
        Returns the file, or None when nothing was simulated or the export failed (the panel says why)."""
        if self.last_result is None:
            self._say("sim", ["nothing to export: press Simulate first"], "#d62728")
            return None
        rollout = int(self.replay.value or 0)
        lines = [
            line for line in self.messages["sim"].splitlines() if not line.startswith(("video", "export"))
        ]
        try:
            video = render.export_rollout(
                self.last_result,
                rollout,
                Path(path or self.video_name.value),
                label=f"rollout {rollout}",
                **options,
            )
        except (render.RenderError, render.RenderInputError, OSError) as exc:
            self._say("sim", [*lines, f"export failed: {exc}"], "#d62728")
            return None
        self._say(
            "sim", [*lines, f"video of rollout {rollout}: {video.path} ({video.seconds:.2f} s)"], "#222"
        )
        return video.path

    def _on_replay(self, change) -> None:
        if not self._syncing and change["new"] is not None and self.last_result is not None:
            self.play(int(change["new"]))

    def _on_time(self, change) -> None:
        if self._syncing or self.last_result is None:
            return
        with self._lock:
            self.scene.show_recording(
                self.last_result.recording, int(self.replay.value or 0), float(change["new"])
            )
