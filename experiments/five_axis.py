"""The paper's experiment 2: five-axis strain regulation of a 10-piece arm.

10 pieces (paper arm), 6 proximal fast / 4 distal slow, tip load 10 N, Kp = 10,
Kd = 2, xi^d = [0, pi/3, pi, 0.85, 0.5, pi/4] on every piece (the arm curls about a
full turn), from the straight rod at rest (experiments/paper.py). Same options,
rows and figures as ``experiments.two_axis``, the digital loop's included: --noise
Q_STD,QD_STD (--noise-seed), --delay S (whole fast periods), --u-max U.

    python -m experiments.five_axis --quick
    python -m experiments.five_axis --controller pd --json out/five_axis/pd.json
"""

from __future__ import annotations

from experiments import paper, two_axis

CONFIG = paper.EXPERIMENT_2
#: --quick: the same arm, gains and horizon, h_f = 0.02 s, h_s = 0.1 s, full plant only.
QUICK = dict(CONFIG, h_fast=0.02, slow_every=5)
QUICK_COST = "the full plant only, h_f = 0.02 s (its cost is mostly compilation)"


def main(argv=None):
    return two_axis.main(argv, name="five_axis", config=CONFIG, quick=QUICK, doc=__doc__,
                         quick_cost=QUICK_COST)


if __name__ == "__main__":
    main()
