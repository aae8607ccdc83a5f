"""Package data of uavmj: MJCF assets, meshes and shipped policies (``importlib.resources``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def path(name: str = "") -> Path:
    """Filesystem path of an asset shipped with the package (``path("world_base.xml")``)."""
    root = Path(str(resources.files(__name__)))
    return root / name if name else root
