# paper_all_frontiers (the paper config then: guided, the large-margin loss, the learner paid 5 x
# r_incre in training) with half of its exploratory decisions uniform over the allowed frontiers
# instead of all of them the nearest exploration frontier: with every exploratory decision
# nearest's, the learner only sees the value of another frontier where its greedy choice already
# departs from nearest, so the accuracy it is paid for can hardly be found. A lever screened for
# the paper's claim (docs/training.md, "Uniform exploration beside the guide": tried, not kept;
# seeds 0 and 1 trained, nothing shipped).
base: paper_all_frontiers
train:
  dqn:
    explore_guide: 0.5
