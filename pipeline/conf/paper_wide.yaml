# paper_all_frontiers (the paper config then) with twice the GCN's width (train.net.hidden: 64, was
# 32; three layers as before): whether the learner lacks the capacity to tell which exploration
# frontiers keep the map accurate. A lever screened for the paper's claim (docs/training.md, "A
# wider network").
base: paper_all_frontiers
train:
  net:
    hidden: 64
