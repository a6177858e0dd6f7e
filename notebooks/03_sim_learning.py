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
# # Learning to juggle in simulation
#
# The paper's protocol [ploeger2020, Sec. 4 and 5.3]: start from a rudimentary expert initialisation
# (`data/policies/expert.json`, a Gaussian over the 21 via-point parameters), draw 25 parameter vectors per
# episode, run each once in the MuJoCo twin under environment noise, score it by its juggling time (the
# binary reward summed: both balls at least 0.6 m above the floor, capped at 10 s), and update the Gaussian
# with eREPS (KL bound 2). Twenty episodes. Notebook 02 derives the update.
#
# The cells below run small versions of the experiments inline; the full studies are command-line
# subcommands (`python -m jugglelib learn | evaluate | sweep | endurance | ablation`) whose results are
# committed under `data/results/` and shown in the second half, next to the paper's figures.
#
# What each cell runs (the test suite runs the notebook in test mode, `JUGGLELIB_TEST_MODE=1`):
#
# | cell | full mode | test mode |
# |---|---|---|
# | the expert | 50 rollouts, 10 s cap | 4 rollouts |
# | one learning run | 20 episodes of 25 rollouts, 10 s cap, seed 0: the committed run's settings | its first episode |
# | the learning video | episodes 1, 5, 10, 20 of that run, 640 x 480 | episode 1, 160 x 120 |
# | learned vs hand-tuned | 30 rollouts of each, 120 s cap | 3 rollouts, 3 s cap |
# | batch size | N = 10, 25, 50; seeds 0-2; 5 episodes; 10 s cap | N = 4, 6; seed 0; 1 episode; 1 s cap |
# | ablation | eREPS, plain eREPS, CMA-ES; seeds 0-1; 5 episodes of 25 rollouts; 10 s cap | seed 0; 2 episodes of 4; 1 s cap |
# | your own settings | 10 episodes of 25 rollouts, louder noise; then catches as the return | 1 episode of 4, 1 s cap |
#
# The committed results (the robustness study's heat map among them) are read, never recomputed, in both
# modes.

# %%
# %matplotlib inline
import json
from pathlib import Path
from tempfile import mkdtemp

import numpy as np
from IPython.display import Image, Markdown, Video, display

from jugglelib import experiments, figures, render
from jugglelib.learning import LearnConfig, RunFolder, learn
from jugglelib.notebook import choose, compare_runs, paper_vs_simulation, repository_root
from jugglelib.policy import JugglingPolicy

ROOT = repository_root()
EXPERT = ROOT / "data" / "policies" / "expert.json"
HAND_TUNED = ROOT / "data" / "policies" / "hand_tuned.json"
RESULTS = ROOT / "data" / "results"
WORK = Path(mkdtemp(prefix="jugglelib-sim-learning-"))

# %% [markdown]
# ## The starting point
#
# The expert is rolled out repeatedly under the default noise (launcher release position and time, ball-1
# seating, torque noise). Like the paper's, it makes a few catches, then drops a ball.

# %%
expert = JugglingPolicy.load(EXPERT)
start = experiments.evaluate_policy(expert, rollouts=choose(50, 4), max_duration=10.0, seed=0)
print(
    f"expert, {start['rollouts']} rollouts: mean {start['mean_duration']:.2f} s, "
    f"mean catches {np.mean(start['catches']):.1f}"
)

# %% [markdown]
# ## One learning run (the paper's Figure 4)
#
# `learn` writes a run folder: the config, every rollout's parameters and return, the learner state after
# every episode (an interrupted run resumes with `--resume`), the final policy and the learning curve. In
# full mode this is exactly the committed run, `python -m jugglelib learn --seed 0`; in test mode its first
# episode.

# %%
config = LearnConfig(policy=str(EXPERT), episodes=choose(20, 1), rollouts=25, max_duration=10.0, seed=0)
run = learn(
    config,
    WORK / "learn",
    on_episode=lambda k, e: print(
        f"episode {k + 1}: mean {e.returns.mean():.2f} s, best {e.returns.max():.2f} s"
    ),
)
figures.learning_curve(run.returns, max_duration=config.max_duration, title="eREPS, seed 0 (this run)")

# %% [markdown]
# **This run against the committed one.** Same settings, same seed: the runs are the same as long as the
# arithmetic is. On the machine that made `data/results/learn/` (the 2-core development machine) they are
# byte-identical: a run depends neither on the thread count nor on the load. On a CPU with other
# floating-point kernels (OpenBLAS picks them by CPU; `jugglelib/blas.py`) the first eREPS update can
# differ from the committed one in its last bits: episode 1 is then the same (it is drawn before any
# update), and from episode 2 on the rollouts differ visibly, because a last-bit change of the Gaussian
# changes the sampled via points and a juggling time is a threshold on a chaotic simulation (an earlier
# machine with AVX-512 kernels ended this run at 9.54 s, against the committed 9.53 s). The cell compares
# the two runs byte for byte and says which case this machine is in; test mode compares episode 1 only.

# %%
same_run = compare_runs(WORK / "learn", RESULTS / "learn")
print("this run against data/results/learn:", same_run.describe())

# %% [markdown]
# Each update moves the Gaussian by the KL bound or less: the second multiplier xi keeps
# KL(pi_k || pi_k+1) <= epsilon although N = 25 samples barely exceed n = 21 dimensions. eta, the weights'
# temperature, drops to 0 once four or more rollouts tie at the 10 s cap (notebook 02, "The juggling
# connection"): from then on the update averages the rollouts at the cap, and only xi bounds the step.

# %%
for name in ("kl", "eta", "xi"):
    print(f"{name:>3} per episode:", np.round([h[name] for h in run.history], 3))
assert all(h["kl"] <= config.epsilon * (1 + 1e-9) for h in run.history)

# %% [markdown]
# ## See it learn: the learning video
#
# The simulation's counterpart of the paper's learning video: one rollout of the mean policy of chosen
# episodes of the run above, side by side, each labelled with its episode and that episode's mean return,
# under the same noise (seed 0). The overlay counts the catches and the juggling time. Full mode shows
# episodes 1, 5, 10 and 20 at 640 x 480 and 20 frames/s; test mode episode 1 (the run has one) at
# 160 x 120 and 5 frames/s. The command line makes the same video of any run folder:
# `python -m jugglelib render data/results/learn --out learning.mp4`.

# %%
learning_video = render.render_learning(
    WORK / "learn",
    WORK / "learning.mp4",
    episodes=choose([1, 5, 10, 20], [1]),
    fps=choose(20.0, 5.0),
    width=choose(640, 160),
    height=choose(480, 120),
)
print(f"{learning_video.frames} frames, {learning_video.seconds:.1f} s")
Video(str(learning_video.path), embed=True, width=640)

# %% [markdown]
# ## The learned mean against the hand-tuned policy (Figure 3(b))
#
# The policy mean of the last episode and the hand-tuned pattern, each rolled out under the same noise
# draws (the paper: 30 rollouts capped at 120 s; `python -m jugglelib evaluate`). In test mode the learned
# mean is that of the single episode above.

# %%
learned = RunFolder(WORK / "learn").final_policy()
cap = choose(120.0, 3.0)
comparison = {
    name: experiments.evaluate_policy(policy, rollouts=choose(30, 3), max_duration=cap, seed=1)["durations"]
    for name, policy in {"learned": learned, "hand-tuned": JugglingPolicy.load(HAND_TUNED)}.items()
}
figures.evaluation(comparison, max_duration=cap)

# %% [markdown]
# ## Batch size and ablation (Figure 3(a) and the paper's argument for the bounded M-step)
#
# Seed studies fan out over an executor: a process pool here, or a Dask cluster
# (`python -m jugglelib sweep --dask --workers 2`, or `--scheduler tcp://host:8786`); the results do not
# depend on the executor. The batch-size study learns at each batch size N from every seed, then
# evaluates each final mean (10 noisy rollouts): full mode N = 10, 25, 50 over seeds 0-2 with 5 episodes
# each; test mode N = 4 and 6, seed 0, 1 episode, 1 s cap.

# %%
quick = LearnConfig(
    policy=str(EXPERT), episodes=choose(5, 1), rollouts=25, max_duration=choose(10.0, 1.0), seed=0
)
batch = experiments.batch_size_study(
    quick, WORK / "batch_size", sizes=choose([10, 25, 50], [4, 6]), seeds=range(choose(3, 1))
)
figures.batch_size_study(
    {int(n): v for n, v in batch["final_mean_duration"].items()}, max_duration=quick.max_duration
)

# %% [markdown]
# The ablation learns with eREPS, with plain eREPS (the same weights, an unbounded weighted fit) and with
# CMA-ES from the same seeds: full mode seeds 0-1, 5 episodes of 25 rollouts; test mode seed 0, 2 episodes
# of 4 rollouts, 1 s cap. Left, the mean return of the sampled rollouts per episode; right, the median KL
# between consecutive search distributions.

# %%
ablation_config = LearnConfig(
    policy=str(EXPERT),
    episodes=choose(5, 2),
    rollouts=choose(25, 4),
    max_duration=choose(10.0, 1.0),
    seed=0,
)
ablation = experiments.ablation_study(ablation_config, WORK / "ablation", seeds=range(choose(2, 1)))
for name, kls in ablation["median_kl"].items():
    print(f"{name:12s} median KL per episode: {np.round(kls, 2)}")
assert max(ablation["median_kl"]["ereps"]) <= ablation_config.epsilon * (1 + 1e-9)
curves = {r["algorithm"]: [] for r in ablation["runs"]}
kls = {name: [] for name in curves}
for r in ablation["runs"]:
    curves[r["algorithm"]].append(r["episode_mean_return"])
    kls[r["algorithm"]].append(r["kl"])
figures.ablation(curves, kls, epsilon=ablation_config.epsilon)

# %% [markdown]
# ## The committed full results
#
# `data/results/` holds the full studies; `data/results/README.md` gives the command and wall time of each.
# The table is the README's (`python -m jugglelib report`), made from the same files.

# %%
display(Markdown(experiments.results_table(RESULTS)))

# %% [markdown]
# The committed figures: the learning curve of seed 0 (Figure 4), its evaluation against the hand-tuned
# policy (Figure 3(b)), the batch-size study over 60 seeds (Figure 3(a)), the same study at N = 25 on the
# fresh seeds 60-119, and the ablation over 5 seeds.

# %%
for png in (
    RunFolder(RESULTS / "learn").learning_curve_file,
    RESULTS / "evaluation" / "evaluation.png",
    RESULTS / "batch_size" / "batch_size.png",
    RESULTS / "exploration_width" / "sigma_0.007_seeds_60-119" / "batch_size.png",
    RESULTS / "ablation" / "ablation.png",
):
    display(Markdown(f"`{png.relative_to(ROOT)}`"), Image(filename=png))

# %% [markdown]
# The evaluation over seeds: the learned means of seeds 0-9 of the batch-size study (N = 25) and the
# hand-tuned policy, 30 rollouts each capped at 120 s, one row per policy (drawn from
# `data/results/evaluation_seeds/evaluation.json`).

# %%
over_seeds = json.loads((RESULTS / "evaluation_seeds" / "evaluation.json").read_text())["policies"]
figures.evaluation_rows(
    {name: r["durations"] for name, r in over_seeds.items()},
    max_duration=next(iter(over_seeds.values()))["max_duration"],
)

# %% [markdown]
# ## The paper and this simulation, side by side
#
# The figures that can be put next to each other, computed from the committed files, with what each pair
# does and does not say. The paper's come from one run on the real robot (the batch-size study from its
# simulation); the simulation's are over seeds wherever the committed studies have them. Two differences
# matter most:
#
# * the hand-tuned policy here was not tuned by a person but by a scripted search (CMA-ES over the
#   pattern's mean with common random numbers; the command is in the policy file's description) that
#   spent about 12 times the learner's budget of rollouts, and it reaches the 120 s cap in every rollout:
#   no learned policy can score above it, so "learned beats hand-tuned" cannot be reproduced here;
# * the endurance tries stop at 33 minutes, so a try that reaches the cap measures "at least 33 minutes".
#
# The exploration width of the expert was chosen on seeds 0-59 (`data/results/exploration_width/`), so the
# learning success on those seeds is optimistic; the fresh seeds 60-119 give the unbiased rate. The
# intervals are Wilson 95% intervals over seeds.

# %%
display(Markdown(paper_vs_simulation(RESULTS, HAND_TUNED)))

# %% [markdown]
# ## Robustness under model mismatch: learned, randomised and search-tuned patterns on perturbed twins
#
# The paper's learned policy beat the hand-tuned one on the real robot (106.82 s against 66.52 s of
# 120 s), and the real robot is a twin that differs from any model. The robustness study
# (`python -m jugglelib robustness`, `data/results/robustness/`) makes such differences on purpose: it
# evaluates the patterns made on the nominal model on 15 perturbed twins, each one named and built from
# one edit of `jugglelib.sim.variant` (the catalogue is `jugglelib.sim.catalogue`): the lab's public
# model's inertials (reading (b)), PD gains +-20%, control delays of 2, 5 and 10 ms, ball mass +-20%
# and radius +-5 mm, ball-funnel friction mu = 0.1 and 0.3, a launcher bias of 1 and 2 cm, and joint
# friction. The groups: eREPS's learned means (seeds 0-9), the same learning with domain randomisation
# (a variant drawn per episode), the pattern search with eREPS's budget of 500 rollouts (seeds 0-9), the
# 5,760-rollout search `hand_tuned.json` and the expert. Variants marked * are outside the randomised
# training distribution.
#
# **Reading** (`data/results/robustness/README.md` has the full paragraph). Delays up to 10 ms, ball
# mass +-20 %, a 5 mm smaller ball and a 1-2 cm launcher bias cost the learned means at most 11 s of their
# median and `hand_tuned` at most 4 s; reading (b)'s inertials, PD gains 20 % off either way, a 5 mm
# bigger ball, funnel friction and the lab's joint friction break every pattern made on the nominal twin
# (learned medians 1.8-4.7 s, `hand_tuned` 1.3-5.7 s). On the perturbed twins the learned means and the
# 5,760-rollout search degrade alike (mean over all variants 61.5 s against 64.6 s), so the paper's
# ordering under mismatch (106.82 s against 66.52 s) is not reproduced. With the same 500 rollouts the
# pattern search juggles in 1 of 10 seeds where eREPS does in 10 of 10. Domain randomisation traded the
# nominal model for one held-out twin: its means juggle on the nominal model in 2 of 10 seeds, but with
# joint friction, where every other pattern fails, in 6 of 10 (median 102.3 s). Seed groups were
# evaluated with 10 rollouts per policy and cell, single policies with 30.

# %%
from jugglelib import robustness

study = robustness.load(RESULTS / "robustness" / "robustness.json")
display(Markdown(robustness.table(study)))
mean_time, at_cap, rows, columns = robustness.heatmap_arrays(study)
figures.robustness(mean_time, at_cap, rows, columns, max_duration=study["settings"]["max_duration"])

# %% [markdown]
# ## Your own research settings, passed as objects
#
# The noise model, the objective (what a rollout's return is), the model variant and the learner with its
# options are objects in the `LearnConfig`; every study takes them and the run folder's `config.json`
# records them in full, so a run repeats exactly and `--resume` refuses different ones. The command line
# reads the same objects from JSON files:
# `python -m jugglelib learn --noise noise.json --objective objective.json --variant variant.json`.
#
# Below: a short learning run under a louder noise model (twice the launcher's release noise), then one
# that maximises the number of catches instead of the juggling time.

# %%
import dataclasses

from jugglelib.objective import Catches
from jugglelib.sim import NoiseModel

SETTINGS_WORK = WORK / "settings"
short = LearnConfig(
    policy=str(EXPERT),
    episodes=choose(10, 1),
    rollouts=choose(25, 4),
    max_duration=choose(10.0, 1.0),
    seed=0,
)

# %% [markdown]
# **A custom noise model.** The launcher releases ball 2 with 2 cm of position noise per axis and 10 ms of
# timing noise (the default: 1 cm and 5 ms); seating and torque noise keep their defaults.

# %%
loud = NoiseModel(release_position_sigma=0.02, release_time_sigma=0.01)
loud_run = learn(dataclasses.replace(short, noise=loud), SETTINGS_WORK / "loud_noise", figures=False)
print("episode mean return (s):", [round(float(r.mean()), 2) for r in loud_run.returns])
print("recorded:", json.loads(RunFolder(SETTINGS_WORK / "loud_noise").config_file.read_text())["noise"])

# %% [markdown]
# **A custom objective.** The return of a rollout is its number of catches (`jugglelib.objective.Catches`);
# any `jugglelib.objective.Objective` subclass works the same way. The episode files keep the juggling
# durations beside the returns.

# %%
catch_run = learn(dataclasses.replace(short, objective=Catches()), SETTINGS_WORK / "catches", figures=False)
print("episode mean catches:", [round(float(r.mean()), 1) for r in catch_run.returns])
assert (catch_run.returns == catch_run.catches).all()
print("recorded:", json.loads(RunFolder(SETTINGS_WORK / "catches").config_file.read_text())["objective"])
