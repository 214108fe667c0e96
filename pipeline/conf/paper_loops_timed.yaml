# paper_loops (nearest frontier's goal or a loop, in training and evaluation) at a tenth of the
# margin weight, the learner told the time: the episode's clock and the robot's exploration ratio
# at every vertex (`train.net.features: clock`), and an episode cut at the step limit ended in
# its targets (`train.dqn.truncation: terminal`), as the paper's return and success end it. At
# this weight paper_loops's seed 0 looped at 6 % of its decisions, mapping far more accurately
# than nearest frontier but running a sixth of its episodes out of steps, its targets
# bootstrapping past the limit as if r_goal were still to come; here a loop that runs the team
# out of steps costs in training what it costs in the evaluation (docs/training.md, "Told the
# time"). Without the margin loss (train.dqn.margin_weight=0) no training episode finished.
base: paper_loops
train:
  net:
    features: clock
  dqn:
    margin_weight: 0.01
    truncation: terminal
