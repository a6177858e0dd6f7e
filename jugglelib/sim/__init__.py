"""MuJoCo simulation of the juggling setup: the model, environment noise and batched rollouts.

MuJoCo [todorov2012] [mujoco-docs]; the model and its sources: jugglelib/assets/wam4/README.md.

=============================  ====================================================================
:func:`load_model`             the scene (arm, funnel, two balls, floor, launcher) as ``mujoco.MjModel``
:func:`rollouts`               N noisy rollouts of one policy, or one rollout of each of N policies
:func:`rollouts_of_parameters` one rollout per reduced parameter vector (rows of an (N, 21) array)
:func:`simulate_references`    rollouts of plain reference arrays (q_ref, qd_ref)
:class:`RolloutOptions`        how rollouts run: noise, model variant, cap, threads, recording
:class:`NoiseModel`            launcher, seating and torque noise (``noise=None``: deterministic)
:class:`ModelVariant`          edits of the model and the controller (:mod:`jugglelib.sim.variant`)
:class:`RolloutResult`         durations (the episodic return), catches, optional recordings
=============================  ====================================================================

The reward and the catch rule are defined in :mod:`jugglelib.reward`.
"""

from jugglelib.sim.model import SCENE_PATH, load_model
from jugglelib.sim.noise import NoiseModel, NoiseModelError, StartNoise
from jugglelib.sim.rollout import (
    DEFAULT_NOISE,
    Recording,
    RolloutInputError,
    RolloutOptions,
    RolloutResult,
    SimulationError,
    UnsafeRolloutError,
    policies_from_vectors,
    rollouts,
    rollouts_of_parameters,
    simulate_references,
)
from jugglelib.sim.variant import NOMINAL, ModelVariant, VariantError

__all__ = [
    "DEFAULT_NOISE",
    "NOMINAL",
    "SCENE_PATH",
    "StartNoise",
    "ModelVariant",
    "NoiseModel",
    "NoiseModelError",
    "Recording",
    "RolloutInputError",
    "RolloutOptions",
    "RolloutResult",
    "SimulationError",
    "UnsafeRolloutError",
    "VariantError",
    "load_model",
    "policies_from_vectors",
    "rollouts",
    "rollouts_of_parameters",
    "simulate_references",
]
