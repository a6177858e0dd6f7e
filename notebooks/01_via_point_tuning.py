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
# # Tuning the via points by hand
#
# Learning starts from a pattern a person sets up: no human can demonstrate an 8 g juggling movement
# by moving the arm, so the paper initialises the policy with **interpretable via points tuned by hand**.
# This notebook is where that is done.
#
# A pattern (`jugglelib.policy`) is
#
# * the **start pose**, fixed by the setup: ball 1 resting in the funnel, held still for 0.1 s while ball 2
#   falls from the launcher;
# * the **entry stroke**: three via points that bring the arm from rest into the rhythm ("the hardest part
#   of the manual parameter tuning", as the paper says);
# * the **cycle** of four via points, repeated: throw 1, catch 2, throw 2, catch 1.
#
# Each via point is a joint position (and velocity), and each segment between two has a duration; cubic
# Hermite splines join them. In the paper's **reduced view** (21 numbers) the velocities at the via points
# are 0, shoulder roll stays at 0, and the cycle is mirror-symmetric: throw 2 and catch 1 are throw 1 and
# catch 2 with the shoulder yaw negated, and both halves of the cycle take equal times. The panel keeps that
# symmetry while you edit (move throw 1 and throw 2 follows); switch "edit" to *full (64)* to break it.
#
# What the panel shows after every change:
#
# * **where the balls go**: the predicted flight of every throw of the stroke and of the cycle
#   (`jugglelib.sim.flight`): where the funnel releases the ball, its arc, apex and landing, drawn as
#   dotted arcs in the 3D view and listed beside it with the catch error, how far (mm) the ball comes down
#   from the ball seat and how early or late (ms) against the via point where its next throw begins. Green
#   is within the funnel's opening, gold on its rim, magenta a miss. Tune by moving a slider until the arcs
#   turn green: no need to press Simulate to see whether a throw reaches the funnel;
# * the 3D view: the arm at the selected via point, the balls where the prediction has them then (at the
#   start: ball 1 in the funnel, ball 2 at the launcher), the via points and the end-effector path of the
#   whole pattern (stroke and one cycle, in green). "camera" frames the whole workspace or one via point;
# * q, qd, qdd of every joint over the stroke and two cycles, with the joint range, velocity and
#   acceleration limits as red bands; a red x marks each violation;
# * the safety report in words (`jugglelib.safety.check`: exact extrema of every spline segment). Sliders in
#   red hold a value outside its limit, orange ones belong to a violated segment. An unsafe pattern is never
#   simulated: the Simulate button is blocked until the report is clean.
#
# **undo** and **redo** step through the edits (a whole drag of one slider is one step). **compare** overlays
# a second pattern, the one last saved or a file, in grey in the plots and the 3D view.
#
# **Simulate** runs a few noisy MuJoCo rollouts (`jugglelib.sim.rollouts`: launcher, seating and torque
# noise), reports the juggling time and catches of each, and plays the first at real speed; the time slider
# scrubs through it and "play from t" plays on from there (pick another rollout under "replay").
# **Improve** runs the paper's learner (eREPS, 20 episodes of 25 noisy rollouts, the learner's budget) from
# the current pattern in the background: the sliders stay usable, the bar shows the episodes and the best
# return so far, "cancel" stops it. Its result is loaded into the sliders as a candidate; undo returns to
# your pattern, and nothing is saved until you press Save. **Save** writes the pattern to `data/policies/` in
# the same JSON format as everywhere else (it refuses to replace a file unless "overwrite" is ticked);
# **Load** reads one back, and a malformed file is reported in the panel without changing anything.

# %%
# %matplotlib inline

import matplotlib.pyplot as plt
import numpy as np

from jugglelib import derivation, spline
from jugglelib.notebook import choose, repository_root
from jugglelib.policy import JugglingPolicy
from jugglelib.tuning import TuningPanel

POLICIES = repository_root() / "data" / "policies"

# %% [markdown]
# The panel starts from the rudimentary expert initialisation (`expert.json`): the public pattern of the
# lab's two-ball demo (docs/references.md, [ploeger2022]), mirror-symmetric with zero via-point velocities. It starts a meshcat server for the 3D view;
# the view is embedded below the controls (it also opens in a browser tab at `panel.scene.url`).

# %%
panel = TuningPanel.from_file(
    POLICIES / "expert.json",
    policy_dir=POLICIES,
    n_rollouts=choose(5, 2),
    max_duration=choose(10.0, 2.0),
)
panel

# %% [markdown]
# ## Where the balls go
#
# The figures beside the view, as text: each throw's apex, flight time and catch error. The expert's first
# throw of ball 1 (the stroke's) comes down on the funnel's rim: that is why it drops after a catch or two.

# %%
for flight in panel.prediction.flights:
    print(flight.describe())

# %% [markdown]
# ## What an unsafe edit looks like
#
# The same edits can be made in code: `panel.spec(via point, joint)` names a slider by its place in the
# pattern (`panel.spec("throw_1->catch_2")` a segment's duration) and `panel.edit(spec, value)` sets it.
# Raising the shoulder pitch of throw 1 (and so of throw 2) to 1.6 rad makes the arm swing much further in
# the same segment times: beyond the velocity and acceleration limits. The report says which joint, which
# segment, how much and when; the panel above shows the same.

# %%
PITCH = panel.spec("throw_1", "shoulder_pitch")
panel.edit(PITCH, 1.6)
print(panel.report.describe())
print("Simulate button blocked:", panel.simulate_button.disabled)
print("not simulated:", panel.simulate() is None)

# %% [markdown]
# Undo takes the edit back: the pattern is safe again and can be simulated.

# %%
panel.undo()
print(panel.report.describe())

# %% [markdown]
# ## Simulating the pattern
#
# One press of Simulate is this call. With the expert pattern the balls are lost after a catch or two:
# that is the starting point the paper describes ("a rudimentary expert", 1 to 3 repeated catches), and what
# tuning by hand and then learning improve on.

# %%
result = panel.simulate()
for i, (duration, catches) in enumerate(zip(result.durations, result.catches, strict=True)):
    print(f"rollout {i}: juggled {duration:.2f} s with {catches} catch(es)")

# %% [markdown]
# ## One segment of the spline, and the paper's a2 and a3
#
# Between two via points the reference is a cubic in the local time $\tau \in [0, t_i]$,
# $q(\tau) = a_0 + a_1\tau + a_2\tau^2 + a_3\tau^3$ (`jugglelib.spline`). The four end conditions
# $q(0) = q_i$, $\dot q(0) = \dot q_i$, $q(t_i) = q_{i+1}$, $\dot q(t_i) = \dot q_{i+1}$ give
#
# $$a_0 = q_i,\quad a_1 = \dot q_i,\quad a_2 = \frac{3(q_{i+1}-q_i)}{t_i^2} - \frac{\dot q_{i+1}+2\dot q_i}{t_i},
#   \quad a_3 = \frac{2(q_i-q_{i+1})}{t_i^3} + \frac{\dot q_{i+1}+\dot q_i}{t_i^2}.$$
#
# The paper [ploeger2020, Sec. 4.1] prints $a_2 = 3(q_{i+1}-q_i)t_i^2 - (\dot q_{i+1}+2\dot q_i)t_i$ and
# $a_3 = 2(q_i-q_{i+1})t_i^3 + (\dot q_{i+1}+\dot q_i)t_i^2$: multiplied by the powers of $t_i$ where
# they must be divided. The units show it ($a_2$ must be in rad/s$^2$; the printed one is in rad s$^2$),
# and so does the segment: below, the expert's throw of ball 1 (from `throw_1` to `catch_2` in 0.1 s)
# with both sets of coefficients.

# %%
expert = JugglingPolicy.load(POLICIES / "expert.json")
ends = (
    expert.cycle_positions[0],
    expert.cycle_velocities[0],
    expert.cycle_positions[1],
    expert.cycle_velocities[1],
)
duration = float(expert.cycle_durations[0])
coefficients = {
    "jugglelib.spline": spline.hermite_coefficients(*ends, duration),
    "as printed": derivation.printed_hermite_coefficients(*ends, duration),
}
misses = {}
for name, c in coefficients.items():
    q_end, qd_end, _ = spline.evaluate(c, duration)
    misses[name] = max(np.abs(q_end - ends[2]).max(), np.abs(qd_end - ends[3]).max())
    print(f"{name:17s}: at tau = t_i it misses the next via point by up to {misses[name]:.3g} (rad, rad/s)")
assert misses["jugglelib.spline"] < 1e-12 and misses["as printed"] > 0.1

joint = int(np.argmax(np.abs(ends[2] - ends[0])))  # the joint that moves most in this segment
tau = np.linspace(0.0, duration, 101)
fig, ax = plt.subplots(figsize=(6, 3.2))
for name, c in coefficients.items():
    ax.plot(tau, spline.evaluate(c[joint], tau)[0], label=name)
ax.plot([0.0, duration], [ends[0][joint], ends[2][joint]], "ko", label="via points throw_1, catch_2")
ax.set(xlabel="tau [s]", ylabel=f"q of joint {joint} [rad]", title="the throw segment of the expert pattern")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## Saving and loading
#
# Type a name under "save as" and press Save: the file lands in `data/policies/` as a policy JSON (with the
# expert's Gaussian re-centred on the tuned via points, ready for learning). An existing file is only
# replaced with "overwrite" ticked. Load lists the files of that folder; a file that is not a valid policy
# is refused with the reason, for example:

# %%
print(panel.load(POLICIES / "does_not_exist.json"))
print(panel.messages["file"])

# %% [markdown]
# `panel.close()` stops the 3D view's server when you are done (it also stops with the kernel).
