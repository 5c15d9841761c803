# Paper-like search (Xu et al. 2025, section 4): 20 x 20 cells, 100 obstacles, 3 patients,
# the rescuers' base of 5 start cells in the south-west corner. The truth below is frozen from
# sim.generator.paper_distribution().sample_seeded(2025, 0) so you can see what the mock flies in.
# Reference for every field: docs/MISSIONS.md.
version: 1
name: quake_a
description: Paper-like collapsed block, 20 x 20 cells of 10 m, static obstacles.

area:
  origin: {lat: 36.2025, lon: 36.1606, alt_m: 90.0}   # cell (0, 0)'s centre, ground level
  cell_m: 10.0
  width: 20
  height: 20
  heading_deg: 0.0

flight:
  altitude_m: 15.0
  speed_mps: 5.0
  acceptance_m: 1.0
  arrival_timeout_factor: 3.0
  dwell_s: 0.0

known_map:
  obstacles: []          # nothing is known before take-off: every obstacle is sensed in flight

truth:                   # what the built-in mock flies in (a real vehicle ignores this section)
  picture: |
    #...........#...#.#.
    #..##......#..#.....
    .###..#.#.....#.....
    ...#....#.P.P....###
    #.....#.#.....#....#
    ......#......#......
    .##...##...#.#.#.#..
    ..#..##........#..##
    .........##..#......
    .###.#......P..#...#
    #.#..#...........##.
    #...##.#.......#..##
    ...#.....##...#...#.
    #.##.#.#.#....##.#.#
    ....#.....#.###...#.
    .....#.#...#....#...
    .#..#...#..#..##..#.
    .S.......#.#........
    SSS....#...#......#.
    .S.................#
  start: [1, 1]          # take off from the centre of the base pad
  flavour: px4
  mode: instant

learner:
  name: explorer           # the paper's SR Sarsa(lambda): name: sarsa_lambda (docs/MISSIONS.md, learner)
  alpha: 0.05
  epsilon: 0.1
  gamma: 0.9
  lambda: 0.9
  traces: accumulating
  use_sr: true
  seed: 7

knowledge_base:
  path: kb/quake_20x20.npz   # relative to this file; created by the first flight or `planner pretrain`
  update: true

search:
  protocol: mission
  strategy: depth_first
  step_budget: 10000
  leg_steps: 200

safety:
  geofence_margin_m: 5.0
  max_alt_m: 60.0
  link_loss_action: rtl
  link_timeout_s: 5.0
  battery_reserve_pct: 25.0
  end_action: rtl
