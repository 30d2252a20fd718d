"""Who may read a daemon file: the group that owns it, named in "permission denied" answers."""
from __future__ import annotations

import grp
from pathlib import Path

__all__ = ["owning_group", "DEFAULT_GROUP"]

#: The group the installation gives the operators (deploy/install.sh), named when nothing can be seen.
DEFAULT_GROUP = "rtmd"


def owning_group(path: Path) -> str:
    """Name of the group owning ``path`` or the nearest folder above it the caller can see (its gid
    when the group has no name, :data:`DEFAULT_GROUP` when none can be seen)."""
    for p in (path, *path.parents):
        try:
            gid = p.stat().st_gid
        except OSError:
            continue
        try:
            return grp.getgrgid(gid).gr_name
        except KeyError:
            return str(gid)
    return DEFAULT_GROUP
