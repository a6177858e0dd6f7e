"""Throughput of jugglelib's rollouts against raw mujoco.rollout and a naive Python loop (one process).

    python benchmarks/bench_rollouts.py [--rollouts 32] [--duration 0.6] [--repeats 3]

All three run the same model (jugglelib.sim.load_model()) from the same initial states with the same
controls: the expert pattern (data/policies/expert.json) without noise, for ``--duration`` seconds, short
enough that no ball drops, so every method simulates exactly the same steps.

- raw: ``mujoco.rollout.Rollout`` with precomputed controls ctrl_k = Kp q_ref(t_k) + Kd qd_ref(t_k);
- jugglelib: ``jugglelib.sim.rollouts`` (reference sampling, chunks, reward and catch bookkeeping);
- naive: a Python loop per step: spline, PD, gravity compensation and clip in numpy, then MuJoCo
  (mj_step1, set the torque, mj_step2).

Also printed (not a goal): the default, noisy 10 s rollouts that stop after a drop, against raw
mujoco.rollout running the full 10 s. Goals (this project's): jugglelib >= 0.9 x raw; >= 4 x naive; 2 threads
>= 1.8 x 1 thread. Timings: best of ``--repeats``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import mujoco
import mujoco.rollout
import numpy as np

from jugglelib.policy import JugglingPolicy
from jugglelib.sim import load_model, rollouts
from jugglelib.sim.model import layout
from jugglelib.sim.noise import StartNoise
from jugglelib.sim.rollout import initial_qpos
from jugglelib.wam import wam4

EXPERT = Path(__file__).resolve().parents[1] / "data" / "policies" / "expert.json"


def best_time(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def initial_states(model: mujoco.MjModel, policy: JugglingPolicy, n: int) -> np.ndarray:
    quiet = StartNoise(np.zeros((n, 3)), np.zeros(n), np.zeros((n, 2)))
    qpos = initial_qpos(np.tile(policy.start_position, (n, 1)), quiet)
    data = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.empty((n, mujoco.mj_stateSize(model, spec)))
    for i in range(n):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = qpos[i]
        mujoco.mj_getState(model, data, states[i], spec)
    return states


def raw_rollout(model, states, control, nthread: int) -> np.ndarray:
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    with mujoco.rollout.Rollout(nthread=nthread if nthread > 1 else 0) as pool:
        _, sensordata = pool.rollout(model, datas, states, control)
    return sensordata


def naive_loop(model, policy: JugglingPolicy, qpos0: np.ndarray, nstep: int) -> np.ndarray:
    """One rollout, everything but the physics in Python each step."""
    spec = wam4()
    lay = layout(model)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    balls = np.empty((nstep, 6))
    q_idx, v_idx = lay.arm_qpos, lay.arm_dof
    for k in range(nstep):
        mujoco.mj_step1(model, data)  # positions, velocities, gravity compensation g(q)
        balls[k] = data.sensordata[lay.sensor_balls]
        q_ref, qd_ref, _ = policy.reference(np.array([k * spec.control_dt]))
        q, qd, g = data.qpos[q_idx], data.qvel[v_idx], data.qfrc_gravcomp[v_idx]
        tau = np.clip(
            spec.kp * (q_ref[0] - q) + spec.kd * (qd_ref[0] - qd) + g, -spec.torque_limit, spec.torque_limit
        )
        # the model's actuators add g and the PD bias; command the control that makes their output tau
        data.ctrl[lay.actuators] = tau - g + spec.kp * q + spec.kd * qd
        mujoco.mj_step2(model, data)
    return balls


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rollouts", type=int, default=32)
    parser.add_argument("--duration", type=float, default=0.6, help="s; the expert drops a ball after 0.65 s")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    policy = JugglingPolicy.load(EXPERT)
    spec = wam4()
    model = load_model()
    n, nstep = args.rollouts, round(args.duration / spec.control_dt)
    t = np.arange(nstep) * spec.control_dt
    q_ref, qd_ref, _ = policy.reference(t)
    control = np.ascontiguousarray(np.broadcast_to(spec.kp * q_ref + spec.kd * qd_ref, (n, nstep, model.nu)))
    states = initial_states(model, policy, n)
    steps = n * nstep
    print(
        f"model: {model.nbody} bodies, {model.ngeom} geoms; {n} rollouts x {nstep} steps ({args.duration} s); cpus: {os.cpu_count()}"
    )

    # correctness first: all three give the same ball trajectories
    lay = layout(model)
    raw = raw_rollout(model, states[:1], control[:1], 1)[0][:, lay.sensor_balls]
    ours = rollouts(policy, 1, noise=None, max_duration=args.duration, record=True)
    naive = naive_loop(model, policy, states[0, 1 : 1 + model.nq], nstep)
    print(
        f"max |ball difference|: jugglelib vs raw {np.abs(ours.recording.balls[0].reshape(nstep, 6) - raw).max():.2e} m,"
        f" naive vs raw {np.abs(naive - raw).max():.2e} m; durations {ours.durations[0]:.3f} s (no drop)"
    )

    rate = {}
    for threads in (1, 2):
        rate[("raw", threads)] = steps / best_time(
            lambda th=threads: raw_rollout(model, states, control, th), args.repeats
        )
        rate[("jugglelib", threads)] = steps / best_time(
            lambda th=threads: rollouts(policy, n, noise=None, max_duration=args.duration, nthread=th),
            args.repeats,
        )
    naive_steps = 2 * nstep
    rate[("naive", 1)] = naive_steps / best_time(
        lambda: [naive_loop(model, policy, states[0, 1 : 1 + model.nq], nstep) for _ in range(2)],
        args.repeats,
    )

    print(f"\nsteps/s (best of {args.repeats})")
    print(f"{'method':<12}{'1 thread':>12}{'2 threads':>12}")
    for method in ("raw", "jugglelib", "naive"):
        two = rate.get((method, 2))
        print(f"{method:<12}{rate[(method, 1)]:>12,.0f}{(f'{two:,.0f}' if two else '-'):>12}")

    def goal(label, value, target):
        print(f"{label:<44}{value:>8.2f}   goal >= {target:<5} {'ok' if value >= target else 'MISSED'}")

    print()
    goal("jugglelib / raw mujoco.rollout, 1 thread", rate[("jugglelib", 1)] / rate[("raw", 1)], 0.9)
    goal("jugglelib / raw mujoco.rollout, 2 threads", rate[("jugglelib", 2)] / rate[("raw", 2)], 0.9)
    goal("jugglelib (1 thread) / naive Python loop", rate[("jugglelib", 1)] / rate[("naive", 1)], 4.0)
    goal("jugglelib 2 threads / 1 thread", rate[("jugglelib", 2)] / rate[("jugglelib", 1)], 1.8)
    goal("raw mujoco.rollout 2 threads / 1 thread", rate[("raw", 2)] / rate[("raw", 1)], 1.8)

    # early stopping: default-noise 10 s rollouts against raw rollouts that must run the whole 10 s
    full = round(10.0 / spec.control_dt)
    q10, qd10, _ = policy.reference(np.arange(full) * spec.control_dt)
    control10 = np.ascontiguousarray(np.broadcast_to(spec.kp * q10 + spec.kd * qd10, (n, full, model.nu)))
    t_raw = best_time(lambda: raw_rollout(model, states, control10, 2), 1)
    result = rollouts(policy, n, seed=0, nthread=2)
    t_ours = best_time(lambda: rollouts(policy, n, seed=0, nthread=2), args.repeats)
    print(
        f"\n10 s episodes, default noise, 2 threads: jugglelib {t_ours:.3f} s per batch of {n} (mean duration "
        f"{result.durations.mean():.3f} s, {result.nstep.sum()} steps simulated) vs raw full-length "
        f"{t_raw:.3f} s: {t_raw / t_ours:.1f}x faster by stopping after the drop"
    )


if __name__ == "__main__":
    main()
