"""Where a robot spec's files are, and the composed URDF they make.

Every file a spec names stays inside the spec's folder, or inside the installed package it
names (``package`` + ``path``; ``package://`` mesh URIs). A problem found in one of those
files is reported against the spec file and the field that led to it
(``robot.toml: urdf.path: …/panda.urdf: malformed XML: …``), so the user knows which line of
their spec to look at.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from clapmpc.errors import RobotSpecError
from clapmpc.robot.spec import RobotSpec
from clapmpc.robot.urdf import (
    UrdfDoc,
    absolutize_meshes,
    attach_urdf,
    bound_continuous_joints,
    package_file,
    parse_urdf,
    read_urdf,
    remove_links,
    resolve_package_path,
)
from clapmpc.specfile import is_inside


@contextmanager
def reported_against(spec: RobotSpec, field: str) -> Iterator[None]:
    """Re-raise a :class:`RobotSpecError` about another file as one about ``spec``'s ``field``."""
    try:
        yield
    except RobotSpecError as exc:
        if exc.file == spec.source and exc.field is not None:
            raise
        raise RobotSpecError(str(exc), file=spec.source, field=field) from None


def _urdf_field(spec: RobotSpec) -> str:
    return "urdf.file" if spec.urdf.file is not None else "urdf.path"


def _in_spec_dir(spec: RobotSpec, relative: str, field: str, what: str) -> Path:
    path = (spec.spec_dir / relative).resolve()
    if not is_inside(path, [spec.spec_dir]):
        raise RobotSpecError(f"{what} {path} lies outside the spec's folder {spec.spec_dir}", file=spec.source,
                             field=field)  # fmt: skip
    return path


def spec_urdf_path(spec: RobotSpec) -> Path:
    """The spec's main URDF file (inside the spec's folder, or inside its package)."""
    src = spec.urdf
    if src.file is not None:
        return _in_spec_dir(spec, src.file, "urdf.file", "the URDF")
    assert src.package is not None and src.path is not None  # guaranteed by UrdfSource
    return resolve_package_path(src.package, src.path, spec.source, "urdf.path")


def spec_srdf_path(spec: RobotSpec) -> Path | None:
    """The spec's SRDF file, if it names one."""
    src = spec.urdf
    if src.srdf is None:
        return None
    if src.package is not None:
        return resolve_package_path(src.package, src.srdf, spec.source, "urdf.srdf")
    return _in_spec_dir(spec, src.srdf, "urdf.srdf", "the SRDF")


def _remove(spec: RobotSpec, doc: UrdfDoc, root: ET.Element) -> None:
    """Cut ``urdf.remove``'s links (and all below them) from ``root``; never a link of the arm."""
    arm_links = {doc.joints[j].child for j in spec.arm.joints if j in doc.joints}
    arm_links |= {doc.joints[j].parent for j in spec.arm.joints if j in doc.joints}
    for i, name in enumerate(spec.urdf.remove):
        field = f"urdf.remove[{i}]"
        if name not in doc.links:
            raise RobotSpecError(f"unknown link {name!r}; available: {', '.join(doc.links)}", file=spec.source,
                                 field=field)  # fmt: skip
        cut = arm_links & set(doc.subtree(name))
        if cut:
            raise RobotSpecError(f"removing {name!r} would cut the arm (link {sorted(cut)[0]!r})", file=spec.source,
                                 field=field)  # fmt: skip
    remove_links(root, spec.urdf.remove)


def mesh_roots(spec: RobotSpec) -> list[Path]:
    """Folders the main URDF's meshes may come from: the spec's folder, or the package's root."""
    if spec.urdf.package is not None and spec.urdf.path is not None:
        found = package_file(spec.urdf.package, spec.urdf.path)
        if found is not None:
            return [found[0]]
    return [spec.spec_dir]


def compose_urdf(spec: RobotSpec) -> UrdfDoc:
    """The spec's URDF with attachments merged, mesh paths absolute, arm joints bounded.

    Raises:
        RobotSpecError: naming the spec file and the field whose file is missing or wrong.
    """
    field = _urdf_field(spec)
    main_path = spec_urdf_path(spec)
    if not main_path.is_file():
        raise RobotSpecError(f"URDF file not found: {main_path}", file=spec.source, field=field)
    with reported_against(spec, field):
        doc = read_urdf(main_path)
        root = copy.deepcopy(doc.root)
        absolutize_meshes(root, main_path.parent, str(main_path), mesh_roots(spec))
    _remove(spec, doc, root)
    links = {e.get("name") for e in root.findall("link")}
    for i, att in enumerate(spec.attach):
        att_path = _in_spec_dir(spec, att.file, f"attach[{i}].file", "the attached URDF")
        if not att_path.is_file():
            raise RobotSpecError(f"attached URDF not found: {att_path}", file=spec.source, field=f"attach[{i}].file")
        if att.parent not in links:
            raise RobotSpecError(
                f"unknown link {att.parent!r}; available: {', '.join(n for n in doc.links if n in links)}",
                file=spec.source,
                field=f"attach[{i}].parent",
            )
        with reported_against(spec, f"attach[{i}].file"):
            attach_urdf(root, read_urdf(att_path), att.parent, att.xyz, att.rpy, roots=[spec.spec_dir])
    bound_continuous_joints(root, set(spec.arm.joints))
    with reported_against(spec, field):
        return parse_urdf(ET.tostring(root, encoding="unicode"), main_path)
