# The paper's dynamic setting: 50 obstacles that move (each moves to a free neighbour with
# probability move_prob per drone step; never into the base, a patient or the drone's cell).
# The truth is drawn by the generator from a seed, so the map is reproducible but not shown here:
# `planner sitl --mission missions/quake_dynamic.yaml` prints it. Searched breadth-first: legs of
# 200 steps, each ending with a flight back to the base along the shortest known free path.
# Reference for every field: docs/MISSIONS.md.
version: 1
name: quake_dynamic
description: Unstable rubble, 20 x 20 cells of 10 m, 50 moving obstacles, breadth-first legs.

area:
  origin: {lat: 36.2040, lon: 36.1630, alt_m: 92.0}
  cell_m: 10.0
  width: 20
  height: 20

flight:
  altitude_m: 15.0
  speed_mps: 5.0

truth:
  generate:
    seed: 2025
    index: 1
    obstacles: 50
    patients: 3
    starts: 5
    dynamic: true
    move_prob: 0.1
  flavour: ardupilot
  mode: instant
  seed: 11               # the mock's stream for obstacle moves

learner:
  name: explorer           # the paper's SR Sarsa(lambda): name: sarsa_lambda (docs/MISSIONS.md, learner)
  alpha: 0.05
  epsilon: 0.1
  gamma: 0.9
  lambda: 0.9
  seed: 7

knowledge_base: kb/quake_20x20.npz   # shared with quake_a: same grid size, lifelong across flights

search:
  protocol: mission
  strategy: breadth_first
  leg_steps: 200
  step_budget: 10000

safety:
  max_alt_m: 60.0
  link_loss_action: hold
  end_action: land
