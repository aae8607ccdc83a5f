"""The simulation core: settings, the MJCF world, the two UAV models, lidar, scenarios, outcomes.

Nothing here imports the tasks, the agents or the tooling above it (``docs/design.md``).
"""
