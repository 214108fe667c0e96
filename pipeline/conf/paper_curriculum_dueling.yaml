# The two levers that each mapped a little more accurately than the paper config, together: the
# curriculum from small maps (paper_curriculum: the first 8 000 of 40 000 decisions on 40 m maps
# with 5 landmarks) and the dueling head (paper_dueling). A variant screened for the paper's
# claim (docs/training.md, "A longer curriculum, the curriculum with a dueling head, ...").
base: paper_curriculum
train:
  seeds: [0, 1, 2]
  net:
    head: dueling
