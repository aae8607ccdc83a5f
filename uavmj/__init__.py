"""uavmj: MuJoCo-physics 1-vs-1 UAV attack/defence duels among lidar-sensed obstacles.

Importing sets ``MUJOCO_GL=egl`` unless the user chose a backend, so that rendering works headless.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
