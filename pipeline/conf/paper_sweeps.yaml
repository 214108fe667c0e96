# The paper config's grid and, beyond the paper, the team-size, communication and noise sweeps:
# the same policies (paper's shipped bundles, or paper's training: the train and select sections
# are paper's, so are their cache keys), the same base cell and map-size sweep bit for bit, and
# the figures of team size, communication and noise (docs/figures/). `make shipped
# CONFIG=paper_sweeps`, ~20 min on 2 cores.
base: paper
evaluate:
  shipped_config: paper
  # one episode seed per map, and the first training seed's policy
  sweeps:
    - {name: team_size, methods: [learned, nearest, em], team_sizes: [2, 4, 5],
       comms: [perfect], map_sets: [main], seeds: 1, train_seeds: 1}
    - {name: comms, methods: [learned, nearest, cost_utility], team_sizes: [3],
       comms: [range20, drop50, delay10], map_sets: [main], seeds: 1, train_seeds: 1}
    - {name: map_size, methods: [learned, nearest, em], team_sizes: [3],
       comms: [perfect], map_sets: [small, large], seeds: 1}
    # the paper's noise against a step between and the bounds used as sigma (harsh)
    - {name: noise, methods: [learned, nearest, em], team_sizes: [3], comms: [perfect],
       map_sets: [main], noises: [mid, harsh], seeds: 1, train_seeds: 1}
