"""The bridge to an autopilot: MAVLink transport, autopilot flavours (PX4 offboard, ArduPilot
GUIDED), cell <-> geo mapping, safety gates and telemetry logs. Imports nothing else of ours."""
