# The paper's setting (Huang, Lin, Englot): 20 evaluation maps of 80 m x 80 m with 20 landmarks,
# a team of 3, the paper's sensor and motion noise, reward constants and episode limits. Every key
# not given here takes its default from pipeline/config.py, where each value's origin is
# commented (the paper, its predecessors, or our choice and why).
maps:
  count: 20
  size: 80.0
  landmarks: 20
  # five starts per map so the team-size sweep (2-5 robots) uses a prefix of the same starts
  robots: 5
sim:
  frontiers:
    # revisiting frontiers only for the landmarks a robot does not observe now (beyond the
    # sonar range, 7.5 m): the paper's "revisiting frontiers near previously visited landmarks".
    # Offered every landmark, a robot can take one revisit 2 m away after another and circle a
    # landmark it already sees (EM at 31 % of its decisions, success 0.51); paper_all_landmarks
    # is the paper config before this (docs/training.md, "Revisiting only landmarks out of
    # sonar range")
    revisit_min_distance: 7.5
train:
  # three training seeds, each its own cached policy; the evaluation runs all three
  seeds: [0, 1, 2]
  # 40 000 decisions (~600 episodes) per seed
  decisions: 40000
  heldout_maps: 20
  threads: 1
  checkpoint_every: 100
  net:
    # the learner chooses among nearest frontier's goal and the allowed revisiting and
    # rendezvous frontiers (loops), in training and evaluation (docs/training.md, "Trained to
    # choose only loops"); paper_all_frontiers.yaml chooses among every frontier
    actions: loops
    # beside the paper's vertex features, the share of the step budget used and the robot's
    # exploration ratio at every vertex, so a value can tell how much time a loop still has
    # (docs/training.md, "Told the time")
    features: clock
  dqn:
    # the demonstrator: nearest frontier, but the nearest allowed revisiting frontier while the
    # robot's pose covariance trace exceeds planners.nearest_revisit.trace; with revisits only
    # out of sonar range it succeeds as often as nearest frontier and maps more accurately, and
    # the learner that follows it too (docs/training.md, "The revisiting demonstrator, revisits
    # out of sonar range"); paper_nearest_demo is the paper config before, guided by nearest
    demonstrator: nearest_revisit
    # half of the exploratory decisions take the demonstrator's goal, half are uniform over the
    # narrowed set (mostly loops) (docs/training.md, "Guided exploration")
    explore_guide: 0.5
    # the large-margin loss of DQN from demonstrations on the demonstrator's choice, beside the
    # TD loss, at a tenth of paper_all_frontiers's weight: at 0 no training episode finished
    # (docs/training.md, "The large-margin loss", "Told the time")
    margin_weight: 0.01
    # the training episodes pay the learner 5 x the paper's r_incre (50); every held-out,
    # validation and evaluation return is the paper's (docs/training.md, "The learner paid for
    # accuracy")
    incre_scale: 5.0
    # an episode cut at the step limit ends in the learner's targets, as the paper's return and
    # success end it (docs/training.md, "Told the time")
    truncation: terminal
select:
  # the snapshot with the best mean return on 20 validation maps x 10 episode seeds (200
  # episodes): on 60 two of the three from-scratch picks were within one failure's return of
  # the next candidate (docs/training.md, "Selecting on 200 validation episodes")
  validation_seeds: 10
evaluate:
  # every method, nearest_revisit (the accuracy-minded nearest frontier) included
  methods: [learned, learned_nocomm, nearest, nearest_revisit, random, cost_utility, em]
  # four episode seeds per map in the base cell (the paired claims: with two, the learned team's
  # return over nearest read +4 [-17, +25], with five -11 [-28, +6]; docs/training.md, "How many
  # episodes a claim needs"); the map-size sweep runs one
  seeds: 4
  map_sets:
    # beyond the paper: smaller and larger areas at the same landmark density
    - {name: small, size: 40.0, landmarks: 5}
    - {name: large, size: 120.0, landmarks: 45}
  # the paper's comparison is the base cell; beside it only the generalisation to other map
  # sizes (every training seed). The team-size, communication and noise sweeps, beyond the
  # paper, are paper_sweeps.yaml's (`make shipped CONFIG=paper_sweeps`): the same policies and
  # base cell, ~20 min on 2 cores against this grid's ~13
  sweeps:
    - {name: map_size, methods: [learned, nearest, em], team_sizes: [3],
       comms: [perfect], map_sets: [small, large], seeds: 1}
figures:
  dpi: 110
  docs: true
