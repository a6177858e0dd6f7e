"""What one video tile shows: a :class:`Clip`, sampled at the frames from a rollout or a session's log.

A clip is posed at each frame from what was recorded at the control step nearest the frame's time
t_f = f / fps: the arm angles and both ball centres of a :class:`jugglelib.sim.Recording` (balls upright:
only their centres are recorded, and they are uniform spheres), or a session's joint log and ball
observations. So every ball is drawn where the simulation (or the tracker) put it; a ball that was not
observed is not drawn. The overlay's figures are the catches so far (the catch rule of
:mod:`jugglelib.reward` applied to every control step up to the frame) and the juggling duration so far,
min(t_f, T) for a rollout that juggled T seconds.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import mujoco
import numpy as np

from jugglelib import reward
from jugglelib.render.errors import RenderInputError
from jugglelib.sim.model import ball_seat_frame, layout, load_model
from jugglelib.validate import float_array, integer, number, positive

DEFAULT_AFTER_DROP = 1.0  # s, a clip goes on this long after the juggling ended (the ball reaches the floor)


@dataclasses.dataclass(frozen=True)
class Clip:
    """One tile of a video, sampled at its frames t_f = f / fps (f = 0 .. F-1); arrays are read-only.

    ``balls`` NaN where a ball is not shown (not observed); ``catches`` and ``juggling`` (s) are the
    overlay's figures so far; ``duration`` (s) the whole juggling duration of the rollout (None: unknown).
    """

    fps: float
    time: np.ndarray  # (F,) s
    arm_q: np.ndarray  # (F, 4) rad
    balls: np.ndarray  # (F, 2, 3) m, world frame
    catches: np.ndarray  # (F,) int
    juggling: np.ndarray  # (F,) s, NaN when unknown
    duration: float | None
    label: str = ""

    def __len__(self) -> int:
        return len(self.time)

    def overlay(self, f: int) -> tuple[str, str]:
        """The overlay of frame ``f``: left column (names) and right column (values), one line each."""
        juggled = self.juggling[f]
        if np.isnan(juggled):
            juggling = "unknown"
        else:
            dropped = self.duration is not None and self.time[f] > self.duration + 1e-9
            juggling = f"{juggled:.2f} s" + (" (dropped)" if dropped else "")
        return "time\ncatches\njuggling", f"{self.time[f]:.2f} s\n{int(self.catches[f])}\n{juggling}"


def _frame_times(start: float, end: float, fps: float) -> np.ndarray:
    """Frame times t_f = start + f / fps for f = 0 .. floor((end - start) fps): every frame up to ``end`` (s)."""
    count = int(math.floor((end - start) * fps + 1e-9)) + 1
    return start + np.arange(count) / fps


def _catches_at(distances: np.ndarray, valid: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Catches (:func:`jugglelib.reward.count_catches`) over the steps 0 .. rows[f], for each frame f.

    ``distances`` (T, 2) m of each ball from the ball seat (NaN: unknown, keeps the ball's class),
    ``valid`` (T,) the steps that count; ball 1 starts caught, ball 2 away (a rollout's start).
    ``rows`` are non-decreasing step indices.
    """
    state = np.array([reward.CAUGHT, reward.AWAY], dtype=np.int8)
    total, start = 0, 0
    out = np.zeros(len(rows), dtype=np.int64)
    for f, row in enumerate(rows):
        stop = int(row) + 1
        if stop > start:
            for b in range(2):
                count, state[b] = reward.count_catches(distances[start:stop, b], state[b], valid[start:stop])
                total += int(count)
            start = stop
        out[f] = total
    return out


def _sampled_clip(fps, time, rows, step_time, arm_q, balls, seat, duration, label) -> Clip:
    """The Clip of frames at ``time`` showing steps ``rows`` of per-step arrays (T, ...) at ``step_time``."""
    distances = np.linalg.norm(balls - seat[:, None, :], axis=-1)
    valid = np.ones(len(step_time), dtype=bool) if duration is None else step_time < duration - 1e-9
    catches = _catches_at(distances, valid, rows)
    juggling = np.full(len(time), np.nan) if duration is None else np.minimum(time, duration)
    arrays = (np.array(time, dtype=float), arm_q[rows], balls[rows], catches, juggling)
    for array in arrays:
        array.setflags(write=False)
    return Clip(float(fps), *arrays, duration=duration, label=str(label))


def clip_from_result(
    result,
    rollout: int = 0,
    *,
    fps: float = 30.0,
    end: float | None = None,
    after_drop: float = DEFAULT_AFTER_DROP,
    label: str = "",
) -> Clip:
    """The clip of rollout ``rollout`` of a :class:`jugglelib.sim.RolloutResult` simulated with ``record=True``.

    Frame f shows the control step nearest t_f = f / fps. The clip ends at ``end`` (s) or ``after_drop`` s
    after the juggling ended, whichever comes first, and never after the last recorded step (a rollout is
    recorded to the end of the chunk in which it dropped a ball: simulate with ``chunk_duration`` equal to
    ``max_duration`` to see the ball reach the floor).
    """
    recording = result.recording
    if recording is None:
        raise RenderInputError("the result has no recording: simulate with record=True")
    rollout = integer(
        rollout, "rollout", minimum=0, maximum=len(result.durations) - 1, error=RenderInputError
    )
    fps = positive(fps, "fps", unit="frames per second", error=RenderInputError)
    after_drop = number(after_drop, "after_drop", minimum=0.0, unit="s", error=RenderInputError)
    arm_q, balls = recording.arm_q[rollout], recording.balls[rollout]
    recorded = np.all(np.isfinite(arm_q), axis=1) & np.all(np.isfinite(balls), axis=(1, 2))
    last = len(recorded) if recorded.all() else int(np.argmin(recorded))
    if last < 1:
        raise RenderInputError(f"rollout {rollout} has no recorded step")
    duration = float(result.durations[rollout])
    stop = min(float(recording.time[last - 1]), duration + after_drop)
    if end is not None:
        stop = min(stop, positive(end, "end", unit="s", error=RenderInputError))
    time = _frame_times(0.0, stop, fps)
    rows = np.minimum(np.rint(time / result.dt).astype(np.intp), last - 1)
    return _sampled_clip(
        fps, time, rows, recording.time, arm_q, balls, recording.seat[rollout], duration, label
    )


def clip_from_log(data: Mapping, *, fps: float = 30.0, label: str = "") -> Clip:
    """The clip of a logged rollout: a session's rollout file as
    :meth:`jugglelib.session.Session.load_rollout` returns it.

    ``data``: ``t`` (n,) s and ``q`` (n, 4) rad, the measured joint angles of every control step;
    ``ball_t`` (m,) s and ``ball_position`` (m, 2, 3) m, the ball observations (NaN: not seen); optional
    ``meta`` with the rollout's juggling duration, ``reward`` (the label) or else ``tracked_reward`` (s).
    Frame f shows the joint sample nearest its time and each ball's nearest observation, or no ball where
    the nearest observation is more than 1.5 observation periods away or NaN. The catches are counted on
    those observations against the ball seat of the measured pose.
    """
    fps = positive(fps, "fps", unit="frames per second", error=RenderInputError)
    for key in ("t", "q", "ball_t", "ball_position"):
        if key not in data:
            raise RenderInputError(f"the rollout log has no {key!r} (expected t, q, ball_t, ball_position)")
    t = float_array(data["t"], "t", shape=(None,), error=RenderInputError)
    q = float_array(data["q"], "q", shape=(len(t), 4), error=RenderInputError)
    ball_t = float_array(data["ball_t"], "ball_t", shape=(None,), error=RenderInputError)
    observed = float_array(
        data["ball_position"],
        "ball_position",
        shape=(len(ball_t), 2, 3),
        finite=False,
        error=RenderInputError,
    )
    if len(t) < 1 or np.any(np.diff(t) < 0) or np.any(np.diff(ball_t) < 0):
        raise RenderInputError(
            f"t must hold at least one sample and t, ball_t must not decrease, got {len(t)} samples"
        )
    balls = np.full((len(t), 2, 3), np.nan)
    if len(ball_t):
        nearest = _nearest(ball_t, t)
        period = float(np.median(np.diff(ball_t))) if len(ball_t) > 1 else 0.0
        close = np.abs(ball_t[nearest] - t) <= 1.5 * period + 1e-9
        balls[close] = observed[nearest[close]]
    model = load_model()
    lay, scratch = layout(model), mujoco.MjData(model)
    seat = np.array([ball_seat_frame(model, row, scratch, lay=lay)[0] for row in q])
    meta = data.get("meta") or {}
    duration = meta.get("reward") if meta.get("reward") is not None else meta.get("tracked_reward")
    time = _frame_times(float(t[0]), float(t[-1]), fps)
    rows = _nearest(t, time)
    return _sampled_clip(
        fps, time, rows, t, q, balls, seat, None if duration is None else float(duration), label
    )


def _nearest(samples: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the sample (sorted ``samples``) nearest each of ``times``."""
    if len(samples) == 1:
        return np.zeros(len(times), dtype=np.intp)
    right = np.clip(np.searchsorted(samples, times), 1, len(samples) - 1)
    left = right - 1
    pick_left = np.abs(times - samples[left]) <= np.abs(samples[right] - times)
    return np.where(pick_left, left, right).astype(np.intp)
