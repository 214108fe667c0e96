# The curriculum from small maps, twice as long: the rounds that start in the first 16 000 of
# the 40 000 decisions collect on 40 m x 40 m training maps with 5 landmarks (paper_curriculum:
# 8 000), the rest on the paper's 80 m maps. The variant to build on after the curriculum's
# three seeds (docs/training.md, "A longer curriculum, the curriculum with a dueling head, ...").
base: paper_margin
train:
  seeds: [0, 1, 2]
  curriculum_decisions: 16000
  curriculum_size: 40.0
  curriculum_landmarks: 5
