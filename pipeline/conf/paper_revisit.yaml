# paper_margin (the paper's reward) with the revisiting demonstrator, kept as a named variant for
# the ablation: guided exploration and the large-margin loss follow nearest_revisit (nearest
# frontier, but the nearest known landmark while the robot's pose covariance trace exceeds
# planners.nearest_revisit.trace) instead of nearest frontier. It finished less often than the
# paper config and no more accurately (docs/training.md, "The revisiting demonstrator").
base: paper_margin
train:
  dqn:
    demonstrator: nearest_revisit
