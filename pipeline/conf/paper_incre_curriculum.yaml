# paper_all_frontiers (the paper config then: the learner paid 5 x r_incre in training) with
# paper_curriculum's curriculum from small maps: the rounds that start in the first 8 000 of the 40
# 000 decisions collect on 40 m x 40 m training maps with 5 landmarks. The two levers that each
# mapped more accurately than paper_margin, together; a lever screened for the paper's claim, three
# seeds shipped, not kept (docs/training.md, "The learner paid for accuracy").
base: paper_all_frontiers
train:
  seeds: [0, 1, 2]
  curriculum_decisions: 8000
  curriculum_size: 40.0
  curriculum_landmarks: 5
