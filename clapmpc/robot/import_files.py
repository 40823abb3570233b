"""Copies of an imported robot's files inside its new folder, so that its spec names only paths inside it.

A URDF that lies in an installed package is referenced there (``package`` + ``path``) when
MuJoCo reads all its meshes; any other URDF, and every attached one, is copied beside the new
``robot.toml`` with the meshes it names (``meshes/<urdf stem>/…``). ``package://`` meshes of an
installed package stay where they are; those found through ``--package-path`` are copied, so
that later commands need nothing extra; a mesh MuJoCo cannot read is converted to STL
(:mod:`clapmpc.robot.mesh_convert`).
"""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from clapmpc.errors import RobotSpecError
from clapmpc.robot.mesh_convert import convert_mesh, converted_name, needs_conversion
from clapmpc.robot.urdf import package_file, read_urdf, resolve_uri, share_dirs


def _stays_in_package(uri: str) -> bool:
    """A ``package://`` mesh of an installed package that MuJoCo reads: the copy keeps its URI."""
    if not uri.startswith("package://") or needs_conversion(uri):
        return False
    package, _, rel = uri.removeprefix("package://").partition("/")
    return package_file(package, rel, installed_only=True) is not None


def needs_copy(urdf_path: Path) -> bool:
    """True when the URDF cannot be referenced where it lies: a mesh to convert, or one from ``--package-path``."""
    root = read_urdf(urdf_path).root
    return any(
        not _stays_in_package(uri) and (uri.startswith("package://") or needs_conversion(uri))
        for uri in (m.get("filename", "") for m in root.iter("mesh"))
        if uri
    )


def copy_urdf(urdf_path: Path, folder: Path, copied: list[Path]) -> str:
    """Copy ``urdf_path`` and its meshes into ``folder``; returns the copy's path relative to ``folder``.

    Every file written is appended to ``copied`` (so that a failed import can remove them).

    Raises:
        RobotSpecError: the URDF or one of its meshes is missing, cannot be read or cannot be copied.
    """
    doc = read_urdf(urdf_path)
    root = ET.fromstring(doc.to_string())
    stem = urdf_path.stem
    mesh_dir = folder / "meshes" / stem
    names: dict[Path, str] = {}
    for mesh in root.iter("mesh"):
        uri = mesh.get("filename", "")
        if not uri or _stays_in_package(uri):
            continue
        source = resolve_uri(uri, urdf_path.parent, str(urdf_path)).resolve()
        if not source.is_file():
            raise RobotSpecError(f"mesh file not found: {source}", file=urdf_path, field=f"mesh {uri!r}")
        if source not in names:
            if needs_conversion(source):
                names[source] = converted_name(source)
                convert_mesh(source, mesh_dir / names[source], urdf_path, uri)
                copied.append(mesh_dir / names[source])
            else:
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
