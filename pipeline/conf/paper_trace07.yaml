# The paper config with its demonstrator revisiting from a pose covariance trace of 0.7
# (planners.nearest_revisit.trace, 0.6 in the paper config, chosen in the world that offered every
# landmark as a revisit): with revisits only out of sonar range nearest-revisit at 0.7 succeeds
# as often as nearest frontier or more on the base cell and both fresh sets, at 0.6 less
# (docs/training.md, "The demonstrator's threshold, again"); its learner, trained, leads the
# paper config's on the base cell and ties it on fresh episodes: not adopted. The
# nearest_revisit baseline of this config's evaluation revisits at 0.7 too.
base: paper
planners:
  nearest_revisit:
    trace: 0.7
select:
  # selected on 60 validation episodes, as measured (docs/training.md)
  validation_seeds: 3
