# A larger area: 60 x 60 cells of 5 m (300 m x 300 m), 900 obstacles, 5 patients, rotated 30
# degrees to follow the street grid. Its knowledge base is its own: the SR tables are per grid size.
# Reference for every field: docs/MISSIONS.md.
version: 1
name: quake_large
description: District-scale search, 60 x 60 cells of 5 m, grid rotated 30 degrees.

area:
  origin: {lat: 36.2100, lon: 36.1500, alt_m: 95.0}
  cell_m: 5.0
  width: 60
  height: 60
  heading_deg: 30.0

flight:
  altitude_m: 20.0
  speed_mps: 4.0
  acceptance_m: 0.8
  arrival_timeout_factor: 3.0

known_map:
  # Collapsed buildings already mapped from the air before the flight (they are obstacles in
  # the truth too); the bridge never sends a setpoint into them.
  obstacles: [[27, 25], [28, 25], [30, 25], [32, 25], [31, 26], [31, 27], [31, 28], [32, 28]]

truth:
  generate:
    seed: 2025
    index: 2
    obstacles: 900
    patients: 5
    starts: 5
    base: [1, 1]
  start: [1, 1]
  flavour: px4
  mode: instant

learner:
  name: explorer           # the paper's SR Sarsa(lambda): name: sarsa_lambda (docs/MISSIONS.md, learner)
  seed: 7

knowledge_base: kb/quake_60x60.npz

search:
  protocol: mission
  strategy: depth_first
  step_budget: 20000

safety:
  geofence_margin_m: 5.0
  max_alt_m: 60.0
  link_loss_action: rtl
  battery_reserve_pct: 30.0
  end_action: rtl
