# The paper config discounting 0.998 per simulation step instead of 0.995 (train.dqn.gamma): a
# step-limit end's lost r_goal, 150 steps after a loop, weighs 0.74 of its size instead of 0.47,
# so a loop taken early has to pay for the time it costs. 0.998 did worse in the first learner
# (no demonstrator, no margin loss, no clock; docs/training.md, "Why each training default");
# this is it in the paper config (docs/training.md, "Discounting less (`paper_gamma998`)"): three
# seeds end fewer episodes at the step limit and succeed as often as nearest frontier or more,
# but loop less and map less accurately than the paper config's; not adopted.
base: paper
train:
  dqn:
    gamma: 0.998
select:
  # selected on 60 validation episodes, as measured (docs/training.md)
  validation_seeds: 3
