# The paper config discounting 0.997 per simulation step (train.dqn.gamma), between the shipped
# 0.995 and paper_gamma998's 0.998: a step-limit end's lost r_goal, 150 steps after a loop, weighs
# 0.64 of its size instead of 0.47 (0.995) or 0.74 (0.998). paper_gamma998 ended fewer episodes
# at the step limit but looped less and mapped less accurately than the paper config's seeds
# (docs/training.md, "Discounting less"). This point between them (docs/training.md, "Discounting
# a little less (`paper_gamma997`)"): three seeds meet success and the return over nearest
# frontier on the base cell but not on fresh episodes, and tie the paper config's seeds on both;
# not adopted.
base: paper
train:
  dqn:
    gamma: 0.997
select:
  # selected on 60 validation episodes, as measured (docs/training.md)
  validation_seeds: 3
