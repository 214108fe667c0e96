# The paper config with the revisiting demonstrator: guided exploration and the large-margin loss
# follow nearest_revisit (nearest frontier, but the nearest known landmark while the robot's pose
# covariance trace exceeds planners.nearest_revisit.trace) instead of nearest frontier
# (docs/training.md, "The revisiting demonstrator").
base: paper
train:
  dqn:
    demonstrator: nearest_revisit
