# paper_all_frontiers (the paper config then: the learner paid 5 x r_incre in training) with
# paper_dueling's dueling head (train.net.head: dueling): the lever that read more accurately than
# paper_margin on the base cell, with the one the paper config keeps. A lever screened for the
# paper's claim (docs/training.md, "The dueling head, paid": tried, not kept; seeds 0 and 1
# trained, nothing shipped).
base: paper_all_frontiers
train:
  net:
    head: dueling
