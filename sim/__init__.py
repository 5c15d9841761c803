"""The rescue grid world: maps, transitions, rewards, dynamic obstacles, a Gymnasium env and the
grid SITL mock (a MAVLink autopilot emulator)."""
