"""jugglelib: reproduce and extend robot toss-juggling with binary rewards (Ploeger, Lutter, Peters, CoRL 2020).

Where each concept of the paper lives:

==========================  =========================================
via points, stroke, cycle   :mod:`jugglelib.policy`
cubic Hermite segments      :mod:`jugglelib.spline`
trajectory verification     :mod:`jugglelib.safety`
robot figures and limits    :mod:`jugglelib.wam` (data in ``assets/wam4.json``)
eREPS, eta and xi           :mod:`jugglelib.ereps` (baselines in :mod:`jugglelib.baselines`)
MuJoCo model and rollouts   :mod:`jugglelib.sim`
notebook test mode          :mod:`jugglelib.notebook`
==========================  =========================================
"""

__version__ = "0.1.0"
