# paper_all_frontiers (the paper config then) whose demonstrator is the EM planner: guided
# exploration and the large-margin loss follow EM's choice (the whole virtual map's predicted
# uncertainty after each trip, plus its task and distance terms; planners.em's constants) instead
# of nearest frontier's. EM reads the virtual map, which a stored exploration graph does not hold,
# so the actors record its choice at every decision (train.dqn.demonstrator). The issue's
# "demonstrations from the EM planner", screened for the paper's claim (docs/training.md, "EM as
# the demonstrator").
base: paper_all_frontiers
train:
  dqn:
    demonstrator: em
