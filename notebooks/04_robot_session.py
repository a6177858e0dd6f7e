# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: -all
#     formats: py:percent
#     notebook_metadata_filter: kernelspec,jupytext,-all
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.6
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # A learning session on the robot, one step per cell
#
# The paper learns on the physical WAM: 20 episodes of 25 rollouts, each rollout one sampled via-point
# vector run by the robot's real-time controller and rewarded by ball tracking. Rollouts that were obviously
# corrupted (a ball hit the launcher, tracking was lost) are repeated with the same parameters. That is
# 56 minutes of experience, spread over hours, with a person resetting the balls. This notebook drives such
# a session cell by cell:
#
# 1. connect to the robot server and show its limits;
# 2. load the policy and the learner, or resume a session after a crash or a kernel restart;
# 3. preview the next sample in meshcat;
# 4. validate it on the server (a dry run);
# 5. move the arm slowly to the start pose, and reset the balls;
# 6. execute one rollout and plot it;
# 7. label it: accept the reward from tracking, override it, or mark it corrupted;
#
# then go back to step 3. After 25 labelled rollouts:
#
# 8. update eREPS and look at the episode summary.
#
# Everything is written to the session folder as it happens (`jugglelib.session`): an fsynced journal,
# one file per rollout, and the learner after each episode. If the kernel dies or this machine crashes,
# run the cells from the top again. `Session.open` resumes exactly where it stopped. An interrupted
# rollout is re-issued under the same idempotency key, so the robot never runs it twice.
#
# The robot side is a server (`python -m jugglelib serve`, see `docs/robot-protocol.md`). Without a robot,
# start the MuJoCo twin in a terminal (`python -m jugglelib keys init robot-keys`, then
# `python -m jugglelib serve --sim --natnet --keys robot-keys`: `--natnet` also serves the twin's balls as
# a NatNet server on 127.0.0.1:1510, as Motive would). In test mode this notebook starts an unpaced twin
# itself and runs one short episode end to end. The balls always come over NatNet: from Motive on the
# real system (README, "OptiTrack Motive"), from the twin here.

# %%
# %matplotlib inline
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from jugglelib import viz
from jugglelib.notebook import choose, repository_root, running_as_test
from jugglelib.policy import JugglingPolicy
from jugglelib.robot import RobotClient
from jugglelib.robot.local import LocalServer
from jugglelib.session import Session
from jugglelib.tracking.client import NatNetClient
from jugglelib.tracking.live import RolloutBalls
from jugglelib.wam import JOINT_NAMES

ROOT = repository_root()
POLICY_FILE = ROOT / "data" / "policies" / "expert.json"
SEED = 1  # the learner's random generator: a session is reproducible from it
N_EPISODES, N_ROLLOUTS = choose(20, 1), choose(25, 3)
ROLLOUT_DURATION = choose(10.0, 1.0)  # s: the paper stops a rollout after 10 s of juggling

BALL_NAMES = ("ball1", "ball2")  # the balls' asset names in Motive (a rigid body or marker set each)
UP_AXIS = 2  # Motive's streaming up axis: 2 for "Z up", 1 for its default "Y up"

if running_as_test():
    natnet_ports = ["--natnet-command-port", "0", "--natnet-data-port", "0"]
    local = LocalServer(fast=True, args=["--natnet", *natnet_ports])  # the twin on free loopback ports
    ENDPOINT, KEYS = local.endpoint, local.keys
    SESSION_FOLDER = local.folder / "session"
    MOTIVE, MOTIVE_COMMAND_PORT = "127.0.0.1", local.ready["natnet"]["command_port"]
else:
    local = None
    ENDPOINT = "tcp://127.0.0.1:5555"  # the robot server (its --bind)
    KEYS = ROOT / "robot-keys"  # from `python -m jugglelib keys init robot-keys`
    SESSION_FOLDER = ROOT / "data" / "sessions" / "robot-session-1"
    MOTIVE, MOTIVE_COMMAND_PORT = "127.0.0.1", 1510  # Motive's address and command port (or the twin's)

# %% [markdown]
# ## 1. Connect, and see what the server allows
#
# The client takes the **lease**: only one client may move the arm. A heartbeat thread renews the lease
# while this kernel lives. If the kernel dies, the lease lapses after `lease_ttl` and the robot holds. The
# limits below are the server's: it checks every trajectory against them itself.

# %%
robot = RobotClient(ENDPOINT, keys=KEYS, name="session-notebook")
info = robot.info
print(
    f"robot {info.robot_id} ({info.backend}), protocol v{info.protocol_version}, server jugglelib {info.server_version}"
)
print(
    f"control loop {1 / info.control_dt:.0f} Hz; speed: {'unpaced' if not np.isfinite(info.speed) else f'{info.speed:g}x real time'}"
)
print(f"{'joint':>15} {'range [rad]':>20} {'|qd| [rad/s]':>13} {'|qdd| [rad/s^2]':>16}")
for j, name in enumerate(info.joint_names):
    lo, hi = info.limits.safe_lower[j], info.limits.safe_upper[j]
    print(
        f"{name:>15} {f'[{lo:.2f}, {hi:.2f}]':>20} {info.limits.velocity[j]:13.1f} {info.limits.acceleration[j]:16.1f}"
    )
print(
    f"start tolerance {info.start_tolerance} rad, tracking-error abort {info.tracking_limit} rad, "
    f"move_to <= {info.move_velocity} rad/s, lease {info.lease_ttl} s"
)
print("state:", robot.get_state())

# %% [markdown]
# The balls come from Motive (or the twin) over NatNet. The client connects on the command port, learns
# the stream's NatNet version and whether frames come by unicast or multicast from the server's reply, and
# finds the two balls by name in Motive's model definitions. A renamed or missing ball stops here, with
# the names Motive has.

# %%
motive = NatNetClient(MOTIVE, command_port=MOTIVE_COMMAND_PORT)
server_info = motive.connect()
mode = f"multicast {server_info.multicast_group}" if server_info.multicast else "unicast"
print(
    f"{server_info.application} {'.'.join(map(str, server_info.app_version))}, NatNet {motive.version}, {mode}"
)
ball_frames = RolloutBalls(motive, BALL_NAMES, up_axis=UP_AXIS)
print("balls:", motive.watch_balls(BALL_NAMES))

# %% [markdown]
# ## 2. The policy and the learner, or the session so far
#
# A new session starts eREPS (KL bound 2) from the expert's Gaussian and draws the first episode's 25
# samples at once. The journal records them, and the learner's random state, before anything runs.
# An existing session folder is resumed instead: the learner is reloaded, its samples are re-drawn and
# checked against the journal, and the next step is where it stopped.

# %%
session = Session.open(
    SESSION_FOLDER,
    JugglingPolicy.load(POLICY_FILE),
    seed=SEED,
    n_episodes=N_EPISODES,
    n_rollouts=N_ROLLOUTS,
    rollout_duration=ROLLOUT_DURATION,
)
print(f"session {session.session_id} in {session.folder}")
print("episodes done:", len(session.summaries()), "of", session.config.n_episodes)
print("next:", session.next_step().describe())

# %% [markdown]
# ## 3. Preview the next sample
#
# Here is the arm at its start pose, with the path the ball seat will follow (the stroke, then the cycle,
# in green). The animation plays the reference the server will run. The real arm lags behind it (low-gain
# PD), so this shows what is commanded, not what will happen.

# %%
step = session.next_step()
scene = viz.Scene(server=None if running_as_test() else True)  # offline in test mode: nothing is served
if step.action == "execute":
    t = np.arange(0.0, ROLLOUT_DURATION, 0.02)
    q_ref = step.policy.reference(t)[0]
    scene.set_path("seat_path", viz.site_path(scene.model, JOINT_NAMES, q_ref))
    qpos = np.tile(scene.model.qpos0, (len(t), 1))
    qpos[:, viz.joint_qpos_addresses(scene.model, JOINT_NAMES)] = q_ref
    scene.animate_qpos(t, qpos)
    print(step.describe(), "| parameters:", np.round(step.theta, 4))
if scene.online:
    from IPython.display import HTML, display

    display(HTML(scene.iframe()))

# %% [markdown]
# ## 4. Validate on the server (a dry run: nothing moves)

# %%
if session.next_step().action == "execute":
    report = session.validate(robot)
    print(
        "safe" if report.safe else "UNSAFE",
        "| at start:",
        report.at_start,
        f"(off by {report.start_error:.4f} rad)",
    )
    for line in report.violations:
        print("  -", line)
    print(f"the run ends at t = {report.end_time:.3f} s (the first via point after {ROLLOUT_DURATION} s)")

# %% [markdown]
# ## 5. Move to the start pose, then reset the balls
#
# This is a slow minimum-jerk move (at most `move_velocity`), followed by a short settle. Then **put ball 1
# into the funnel and load the launcher.** The twin does this by itself.

# %%
if session.next_step().action == "execute":
    move = session.move_to_start(robot)
    off = np.max(np.abs(robot.get_state().q - session.next_step().policy.start_position))
    print(
        f"move {move.status}{': ' + move.reason if move.reason else ''}; off the start pose by {off:.4f} rad"
    )


# %% [markdown]
# ## 6. Execute one rollout and look at it
#
# The server checks the trajectory again, runs it at 500 Hz, and returns the joint log and the ball
# observations. A large tracking error aborts the run to hold. The `stop` socket (`robot.stop()`, from any
# allowed client) aborts at any time.


# %%
def plot_rollout(session, record):
    data = session.load_rollout(record)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    for j, name in enumerate(JOINT_NAMES):
        (line,) = axes[0].plot(data["t"], data["q"][:, j], label=name)
        axes[0].plot(data["t"], data["q_ref"][:, j], "--", color=line.get_color(), lw=0.8)
    axes[0].set(xlabel="t [s]", ylabel="q [rad]", title="joints: measured (solid), commanded (dashed)")
    axes[0].legend(fontsize=7)
    if len(data["ball_t"]):
        for b in range(2):
            axes[1].plot(data["ball_t"], data["ball_position"][:, b, 2], label=f"ball {b + 1}")
    axes[1].axhline(0.6, color="r", lw=0.8, label="0.6 m")
    axes[1].set(
        xlabel="t [s]", ylabel="height [m]", title=f"balls: juggling {record.tracked_reward or 0:.2f} s"
    )
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    plt.show()


if session.next_step().action == "execute":
    record = session.execute(robot, balls=ball_frames)
    outcome = f"{record.status}{': ' + record.reason if record.reason else ''}"
    print(
        f"rollout {outcome}; tracked reward {record.tracked_reward} s{' (replayed)' if record.replayed else ''}"
    )
    if record.file is not None:
        plot_rollout(session, record)

# %% [markdown]
# The same rollout drawn in the twin's scene: the measured joint angles and the observed balls of the
# rollout file, frame by frame (`jugglelib.render.render_log`; a ball the tracker did not see is not drawn).

# %%
from tempfile import mkdtemp

from IPython.display import Video, display

from jugglelib import render

executed = [r for r in session.records() if r.file is not None and r.status in ("done", "aborted")]
if executed:
    shown = executed[-1]
    replay = render.render_log(
        session.load_rollout(shown),
        Path(mkdtemp(prefix="jugglelib-replay-")) / "replay.mp4",
        label=f"episode {shown.episode + 1}, rollout {shown.index + 1}",
        fps=choose(30.0, 10.0),
        width=choose(480, 160),
        height=choose(360, 120),
    )
    display(Video(str(replay.path), embed=True, width=480))

# %% [markdown]
# ## 7. Label it
#
# By default the reward is the juggling time read from the ball tracks (`jugglelib.tracking`, where a
# ball hidden in the funnel counts as unknown, not as dropped). There are two alternatives:
#
# * `OVERRIDE = seconds` when you saw otherwise (the journal records that it was your call);
# * `CORRUPTED = True` for an obvious environment error. The rollout is then repeated with the same
#   parameters, as in the paper.

# %%
OVERRIDE, CORRUPTED, NOTE = None, False, ""
if session.next_step().action == "label":
    labelled = session.label(reward=OVERRIDE, corrupted=CORRUPTED, note=NOTE)
    print(f"labelled {labelled.label}: reward {labelled.reward} s")
print("next:", session.next_step().describe())

# %% [markdown]
# ## After a stop: the deliberate reset
#
# A stop latches the robot server: `robot.stop()` from any allowed client, a tracking-error abort, the
# lease lapsing while the server aborts on client loss, or a robot fault. The arm holds, and every motion
# is refused, with the reason and the time, until the lease holder acknowledges the stop. Acknowledge only
# once the robot and the balls are safe to move again. The next rollout then moves to the start pose
# first. In test mode the cell stops the twin itself, to show the reset.

# %%
if running_as_test():
    robot.stop()
state = robot.get_state()
if state.mode == "stopped":
    print(state.stop.describe())
    ACKNOWLEDGE = running_as_test()  # set to True once it is safe to move again
    if ACKNOWLEDGE:
        session.acknowledge_stop(robot)
        print("acknowledged: the next execute moves to the start pose first", robot.get_state().needs_move)

# %% [markdown]
# Go back to step 3 for the next rollout. In test mode the rest of the episode runs unattended below,
# with the same calls (execute, then the tracked reward, or a repeat if the robot aborted).

# %%
if running_as_test():
    while session.next_step().action in ("execute", "label"):
        if session.next_step().action == "execute":
            session.execute(robot, balls=ball_frames)
        else:
            session.auto_label()
    print("next:", session.next_step().describe())

# %% [markdown]
# ## 8. Update eREPS and look at the episode
#
# Once every rollout of the episode is labelled, the learner is told the 25 returns. The new learner is
# saved, and the next episode's samples are drawn (and journaled) at once.

# %%
if session.next_step().action == "update":
    summary = session.update()
    learner = summary["learner"]
    print(
        f"episode {summary['episode']}: mean return {summary['return_mean']:.2f} s, best {summary['return_max']:.2f} s, "
        f"{summary['n_success']} of {session.config.n_rollouts} juggled the full {ROLLOUT_DURATION} s; "
        f"{summary['n_corrupted']} repeats, {summary['n_unsafe']} unsafe; {summary['experience_s']:.0f} s of experience"
    )
    print(
        f"eREPS: KL {learner.get('kl', float('nan')):.3f} nats, eta {learner.get('eta', float('nan')):.3g}, ESS {learner.get('ess', float('nan')):.1f}"
    )

records = [r for r in session.records() if r.label == "ok"]
if records:
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.plot(
        [r.episode + 1 + 0.6 * (r.index / session.config.n_rollouts - 0.5) for r in records],
        [r.reward for r in records],
        ".",
    )
    ax.set(xlabel="episode", ylabel="return [s]", title="every labelled rollout")
    plt.show()

# %%
scene.close()
robot.close()  # releases the lease; the robot holds
motive.close()
if local is not None:
    local.close()
