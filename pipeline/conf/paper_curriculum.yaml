# paper_margin (the paper's reward) with a curriculum from small maps (train.curriculum_decisions:
# the rounds that start in the first 8 000 of the 40 000 decisions collect on 40 m x 40 m training
# maps with 5 landmarks, the 40 m map set's density; pipeline/agents/training.py,
# curriculum_config): short episodes first, where the goal and the sigma_max failures come within a
# few decisions. A lever screened for the paper's claim (docs/training.md, "Prioritised replay, a
# dueling head, a curriculum from small maps").
base: paper_margin
train:
  # three training seeds, as the paper config (seed 0 screened first, docs/training.md)
  seeds: [0, 1, 2]
  curriculum_decisions: 8000
  curriculum_size: 40.0
  curriculum_landmarks: 5
