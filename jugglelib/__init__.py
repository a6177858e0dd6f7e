"""jugglelib: reproduce and extend robot toss-juggling with binary rewards (Ploeger, Lutter, Peters, CoRL 2020).

Where each concept of the paper lives:

===============================  ===================================================================
via points, stroke, cycle        :mod:`jugglelib.policy` (parameter views 64 <-> 21, policy JSON)
cubic Hermite segments           :mod:`jugglelib.spline`
trajectory verification          :mod:`jugglelib.safety`
robot figures and limits         :mod:`jugglelib.wam` (data in ``assets/wam4.json``)
eREPS, eta and xi                :mod:`jugglelib.ereps` (baselines in :mod:`jugglelib.baselines`)
binary reward (0.6 m), catches   :mod:`jugglelib.reward`
MuJoCo model, rollouts, noise    :mod:`jugglelib.sim` (model files in ``assets/wam4/``)
learning protocol, run folder    :mod:`jugglelib.learning`
experiments (paper's figures)    :mod:`jugglelib.experiments`, :mod:`jugglelib.figures`
seed studies on clusters         :mod:`jugglelib.executors`
robot protocol, client, server   :mod:`jugglelib.robot` (spec in ``docs/robot-protocol.md``)
real-robot session on disk       :mod:`jugglelib.session`
ball tracking (OptiTrack NatNet) :mod:`jugglelib.tracking`
3-D view, tuning panel           :mod:`jugglelib.viz`, :mod:`jugglelib.tuning`
command line                     :mod:`jugglelib.cli` (``python -m jugglelib --help``)
notebook test mode               :mod:`jugglelib.notebook`
===============================  ===================================================================
"""

__version__ = "0.1.0"
