"""Meshes MuJoCo cannot read (COLLADA, PLY, GLB, OFF…) converted once into STL at import.

MuJoCo decodes STL, OBJ and MSH only; Pinocchio (assimp) reads more, but both models must see
the same geometry. ``clapmpc robot import`` therefore converts every other mesh with trimesh
into the new robot's folder, with the file's own unit and node transforms applied, and both
models load the converted file.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from clapmpc.errors import RobotSpecError

MUJOCO_MESH_FORMATS = (".stl", ".obj", ".msh")


def needs_conversion(path: str | Path) -> bool:
    """True for a mesh file MuJoCo cannot decode."""
    return Path(str(path)).suffix.lower() not in MUJOCO_MESH_FORMATS


def converted_name(source: Path) -> str:
    """The STL name of a converted mesh: its stem plus a digest of its bytes (two ``base.dae`` stay apart)."""
    digest = hashlib.sha256(source.read_bytes()).hexdigest()[:8]
    return f"{source.stem}_{digest}.stl"


def convert_mesh(source: Path, target: Path, urdf: str | Path, uri: str) -> None:
    """Write ``source`` as a binary STL at ``target``.

    Raises:
        RobotSpecError: trimesh cannot read the file, or it holds no triangles.
    """
    try:
        import trimesh
    except ImportError:  # a regular dependency; a hand-made environment may lack it
        raise RobotSpecError(
            f"{source.suffix} meshes need trimesh to be converted (pip install -c constraints.txt trimesh pycollada)",
            file=urdf,
            field=f"mesh {uri!r}",
        ) from None
    try:
        mesh = trimesh.load(str(source), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for files it cannot decode
        raise RobotSpecError(
            f"cannot read mesh {source.name}: {type(exc).__name__}: {exc}", file=urdf, field=f"mesh {uri!r}"
        ) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise RobotSpecError(f"mesh {source.name} holds no triangles", file=urdf, field=f"mesh {uri!r}")
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(trimesh.exchange.stl.export_stl(mesh))
