"""Videos of what jugglelib makes: a policy's rollout, the progress of a learning run, the tuning panel's
Simulate, a session's logged rollout."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence

from jugglelib import sim
from jugglelib.policy import JugglingPolicy
from jugglelib.render.clips import DEFAULT_AFTER_DROP, Clip, clip_from_log, clip_from_result
from jugglelib.render.errors import RenderInputError
from jugglelib.render.scene import LAYOUTS, _camera
from jugglelib.render.video import Video, render_clips
from jugglelib.validate import integer, one_of, positive
from jugglelib.wam import wam4


def _duration(value, name: str = "duration") -> float:
    """A clip length (s): a positive multiple of the 2 ms control step (the simulation's rule)."""
    value = positive(value, name, unit="s", error=RenderInputError)
    dt = wam4().control_dt
    if abs(round(value / dt) * dt - value) > 1e-9 * max(1.0, value):
        raise RenderInputError(f"{name} must be a multiple of the {dt} s control step, got {value!r} s")
    return value


def rollout_clip(
    policy: JugglingPolicy,
    *,
    seed: int | None = 0,
    duration: float = 10.0,
    fps: float = 30.0,
    after_drop: float = DEFAULT_AFTER_DROP,
    label: str | None = None,
    options: sim.RolloutOptions | None = None,
) -> Clip:
    """Simulate one rollout of ``policy`` (its pattern: the mean) and return its clip.

    ``options``: the noise model and the model variant of the rollout (:class:`jugglelib.sim.RolloutOptions`;
    default: the documented noise on the nominal model; a learning run's are its config's); ``seed``: the
    noise's seed, or None for a noise-free rollout. The rollout is capped at ``duration`` (s) and simulated
    to the end (one chunk), so a dropped ball is seen falling for ``after_drop`` s. ``label`` defaults to
    the policy's name.
    """
    if not isinstance(policy, JugglingPolicy):
        raise RenderInputError(f"policy must be a JugglingPolicy, got {type(policy).__name__}")
    if seed is not None:
        seed = integer(seed, "seed", minimum=0, error=RenderInputError)
    duration = _duration(duration)
    options = sim.RolloutOptions() if options is None else options
    if not isinstance(options, sim.RolloutOptions):
        raise RenderInputError(
            f"options must be a jugglelib.sim.RolloutOptions, got {type(options).__name__}"
        )
    options = dataclasses.replace(
        options,
        noise=None if seed is None else options.noise,
        max_duration=duration,
        record=True,
        chunk_duration=duration,
    )
    result = sim.rollouts(policy, 1, seed=seed, options=options)
    name = policy.name if label is None else label
    return clip_from_result(result, 0, fps=fps, after_drop=after_drop, label=name)


def render_policy(
    policy: JugglingPolicy,
    out: str | os.PathLike,
    *,
    seed: int | None = 0,
    duration: float = 10.0,
    fps: float = 30.0,
    **view,
) -> Video:
    """A video of one rollout of ``policy`` (see :func:`rollout_clip`) in ``out`` (.mp4 or .gif);
    ``view``: ``camera``, ``width``, ``height``, ``on_frame`` of :func:`render_clips`."""
    _camera(view.get("camera", "arm"))  # before anything is simulated
    return render_clips([rollout_clip(policy, seed=seed, duration=duration, fps=fps)], out, **view)


@dataclasses.dataclass(frozen=True)
class EpisodeMean:
    """The mean policy of one episode of a learning run (the Gaussian its rollouts were drawn from)."""

    episode: int  # 1-based, as in the learning curve
    policy: JugglingPolicy
    mean_return: float  # s, mean juggling duration of the episode's rollouts


def episode_means(folder: str | os.PathLike, episodes: Sequence[int]) -> list[EpisodeMean]:
    """The mean policy and mean return of each chosen episode (1-based) of the run folder ``folder``.

    Episode 1's rollouts were drawn around the start policy's mean; episode k's (k > 1) around the mean
    of the learner state saved after episode k - 1 (:meth:`jugglelib.learning.RunFolder.sampling_mean`,
    which counts from 0).
    """
    from jugglelib.learning import RunFolder

    run = RunFolder(folder)
    done = run.completed_episodes()
    if done == 0:
        raise RenderInputError(f"{run.out} holds no finished episode")
    episodes = [integer(k, "episode", minimum=1, maximum=done, error=RenderInputError) for k in episodes]
    if not episodes:
        raise RenderInputError("choose at least one episode")
    start = run.start_policy()
    returns, _ = run.load_episodes(done)
    means = []
    for episode in episodes:
        k = episode - 1  # the run folder's numbering
        policy = start.from_vector(run.sampling_mean(k))
        means.append(EpisodeMean(episode, policy, float(returns[k].mean())))
    return means


def learning_clips(
    folder: str | os.PathLike,
    episodes: Sequence[int] = (1, 5, 10, 20),
    *,
    seed: int | None = 0,
    duration: float | None = None,
    fps: float = 30.0,
) -> list[Clip]:
    """One clip per chosen episode of a learning run: a rollout of the episode's mean policy, labelled
    with the episode and its mean return, run as the episode's rollouts ran (the run's noise model and the
    episode's model variant, ``LearnConfig.rollout_options``). Every clip has the same noise draw
    (``seed``; None: none); ``duration`` defaults to the run's ``max_duration``."""
    from jugglelib.learning import RunFolder

    config = RunFolder(folder).read_config()
    duration = config.max_duration if duration is None else duration
    return [
        rollout_clip(
            mean.policy,
            seed=seed,
            duration=duration,
            fps=fps,
            label=f"episode {mean.episode}: mean return {mean.mean_return:.2f} s",
            options=config.rollout_options(mean.episode - 1),
        )
        for mean in episode_means(folder, episodes)
    ]


def render_learning(
    folder: str | os.PathLike,
    out: str | os.PathLike,
    *,
    episodes: Sequence[int] = (1, 5, 10, 20),
    seed: int | None = 0,
    duration: float | None = None,
    fps: float = 30.0,
    **view,
) -> Video:
    """The progress video of a learning run (the simulation's counterpart of the paper's learning video):
    the mean policy of each chosen episode (:func:`learning_clips`), side by side or in sequence;
    ``view``: ``camera``, ``width``, ``height``, ``layout``, ``on_frame`` of :func:`render_clips`."""
    _camera(view.get("camera", "arm"))  # before anything is simulated
    one_of(view.get("layout", "grid"), "layout", LAYOUTS, error=RenderInputError)
    clips = learning_clips(folder, episodes, seed=seed, duration=duration, fps=fps)
    return render_clips(clips, out, **view)


def export_rollout(
    result, rollout: int, out: str | os.PathLike, *, label: str = "", fps: float = 30.0, **view
) -> Video:
    """A video of rollout ``rollout`` of a recorded :class:`jugglelib.sim.RolloutResult` (what the tuning
    panel's Simulate shows), to the end of its recording; ``view`` as for :func:`render_clips`."""
    return render_clips([clip_from_result(result, rollout, fps=fps, label=label)], out, **view)


def render_log(data: Mapping, out: str | os.PathLike, *, label: str = "", fps: float = 30.0, **view) -> Video:
    """A video of a logged rollout (a session's rollout file, see :func:`clip_from_log`): the twin's
    scene posed by the measured joint angles and the observed balls; ``view`` as for :func:`render_clips`."""
    return render_clips([clip_from_log(data, fps=fps, label=label)], out, **view)
