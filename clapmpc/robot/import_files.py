"""Copies of an imported robot's files inside its new folder, so that its spec names only paths inside it.

A URDF that lies in an installed package is referenced there (``package`` + ``path``); any other
URDF, and every attached one, is copied beside the new ``robot.toml`` with the meshes it names
(``meshes/<urdf stem>/…``; ``package://`` meshes stay where they are).
"""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from clapmpc.errors import RobotSpecError
from clapmpc.robot.urdf import read_urdf, resolve_uri, share_dirs


def copy_urdf(urdf_path: Path, folder: Path, copied: list[Path]) -> str:
    """Copy ``urdf_path`` and its meshes into ``folder``; returns the copy's path relative to ``folder``.

    Every file written is appended to ``copied`` (so that a failed import can remove them).

    Raises:
        RobotSpecError: the URDF or one of its meshes is missing or cannot be copied.
    """
    doc = read_urdf(urdf_path)
    root = ET.fromstring(doc.to_string())
    stem = urdf_path.stem
    mesh_dir = folder / "meshes" / stem
    names: dict[Path, str] = {}
    for mesh in root.iter("mesh"):
        uri = mesh.get("filename", "")
        if not uri or uri.startswith("package://"):
            continue
        source = resolve_uri(uri, urdf_path.parent, str(urdf_path)).resolve()
        if not source.is_file():
            raise RobotSpecError(f"mesh file not found: {source}", file=urdf_path, field=f"mesh {uri!r}")
        if source not in names:
            names[source] = _free_name(source.name, set(names.values()))
            for sibling in [source, *_companions(source)]:
                target = mesh_dir / (names[source] if sibling == source else sibling.name)
                _copy(sibling, target, copied)
        mesh.set("filename", f"meshes/{stem}/{names[source]}")
    target = folder / f"{stem}.urdf"
    if target.resolve() != urdf_path.resolve():
        _write(target, ET.tostring(root, encoding="unicode"), copied)
    return target.name


def _free_name(name: str, taken: set[str]) -> str:
    """``name``, or ``k_name`` for the first free ``k`` (two meshes of one name from two folders)."""
    out, k = name, 1
    while out in taken:
        out, k = f"{k}_{name}", k + 1
    return out


def _companions(mesh: Path) -> list[Path]:
    """Files a mesh format reads beside the mesh: an OBJ's material library."""
    mtl = mesh.with_suffix(".mtl")
    return [mtl] if mesh.suffix.lower() == ".obj" and mtl.is_file() else []


def _copy(source: Path, target: Path, copied: list[Path]) -> None:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)
    except OSError as exc:
        raise RobotSpecError(f"cannot copy {source} to {target}: {exc.strerror or exc}", field="--out") from None
    copied.append(target)


def _write(target: Path, text: str, copied: list[Path]) -> None:
    try:
        target.write_text(text)
    except OSError as exc:
        raise RobotSpecError(f"cannot write {target}: {exc.strerror or exc}", field="--out") from None
    copied.append(target)


def remove_copies(copied: list[Path]) -> None:
    """Delete the files :func:`copy_urdf` wrote (after a failed import)."""
    for path in copied:
        path.unlink(missing_ok=True)


def package_reference(path: Path) -> tuple[str, str] | None:
    """(package, path inside it) of a file in an installed data package, else None."""
    for share in share_dirs():
        try:
            rel = path.resolve().relative_to(share.resolve())
        except ValueError:
            continue
        package, *rest = rel.parts
        return package, "/".join(rest)
    return None


def toml_value(value: Any) -> str:
    """``value`` (a bool, number, string or list of them) as a TOML value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(type(value))
