# paper_margin (the paper's reward) with proportional prioritised replay (train.dqn.prioritized: a
# transition is drawn by its last TD error and its loss importance-weighted;
# pipeline/agents/gcn_dqn.py, PrioritizedReplay), so that the rare sigma_max failures and their
# -100 are replayed more often. A lever screened for the paper's claim, one seed (docs/training.md,
# "Prioritised replay, a dueling head, a curriculum from small maps").
base: paper_margin
train:
  # one training seed: a screen of the lever (the paper config ships three)
  seeds: [0]
  dqn:
    prioritized: true
