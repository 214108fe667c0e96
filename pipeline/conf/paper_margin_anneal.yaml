# paper_margin (the paper's reward) with the large-margin loss annealed: its weight falls linearly
# from 0.1 to 0 over the 40 000 decisions (train.dqn.margin_end_fraction), so the early,
# nearest-guided learning keeps nearest frontier's choices and the late updates are the TD loss's
# alone, free to depart from nearest where the return says so. A lever screened for the paper's
# claim (docs/training.md, "The margin loss annealed").
base: paper_margin
train:
  seeds: [0, 1, 2]
  dqn:
    margin_end_fraction: 0.0
