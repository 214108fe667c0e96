# The 800-pair test again on episodes nobody has read: paper_confirm's methods, maps and reading
# rule, 40 episode seeds of their own base seed (9400). Declared for the team shipped with
# 200-episode selection, whose bars the 800 pairs of 9300 met on a second look and 240 fresh
# pairs (9100, 9200) missed 2 of at their edges (docs/training.md, "Selecting on 200 validation
# episodes"). `make shipped CONFIG=paper_confirm_9400`, ~55 min on 2 cores; its answer is
# results/paper_confirm_9400/targets.md.
base: paper_confirm
evaluate:
  base_seed: 9400
