"""Where ``package://`` resources are: installed data packages, and the user's package folders.

``package://pkg/rel`` resolves inside an installed data package (cmeel's ``share`` folder, as
``example-robot-data`` installs) or a Python package, else inside the folders given by
``clapmpc robot import --package-path`` (:func:`package_paths`), ``$CLAPMPC_PACKAGE_PATH`` or
``$ROS_PACKAGE_PATH``: each is a package itself, holds packages, or holds folders of them.
"""

from __future__ import annotations

import os
import sys
import sysconfig
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

from clapmpc.errors import RobotSpecError
from clapmpc.specfile import is_inside

PACKAGE_PATH_ENV = "CLAPMPC_PACKAGE_PATH"  # ':'-separated folders that hold ROS-style packages
_PACKAGE_PATHS: ContextVar[tuple[Path, ...]] = ContextVar("package_paths", default=())


def share_dirs() -> list[Path]:
    """Folders that hold installed data packages (cmeel's ``share``, ``<prefix>/share``)."""
    roots = {Path(p) for p in sys.path if p} | {Path(sysconfig.get_paths()["purelib"])}
    dirs = [r / "cmeel.prefix" / "share" for r in sorted(roots)]
    dirs.append(Path(sys.prefix) / "share")
    return [d for d in dirs if d.is_dir()]


@contextmanager
def package_paths(dirs: Sequence[Path]) -> Iterator[None]:
    """Within the block, ``package://`` URIs also resolve inside ``dirs`` (``--package-path``)."""
    token = _PACKAGE_PATHS.set(tuple(Path(d).resolve() for d in dirs))
    try:
        yield
    finally:
        _PACKAGE_PATHS.reset(token)


def user_package_dirs() -> list[Path]:
    """Folders given by ``--package-path``, ``$CLAPMPC_PACKAGE_PATH`` and ``$ROS_PACKAGE_PATH``."""
    dirs = list(_PACKAGE_PATHS.get())
    for var in (PACKAGE_PATH_ENV, "ROS_PACKAGE_PATH"):
        dirs += [Path(p) for p in os.environ.get(var, "").split(os.pathsep) if p]
    return [d for d in dirs if d.is_dir()]


def _user_package_roots(package: str) -> list[Path]:
    """A package folder in a user folder: the folder itself, ``DIR/package`` or ``DIR/*/package``."""
    roots = []
    for d in user_package_dirs():
        if d.name == package:
            roots.append(d)
        roots.append(d / package)
        roots += sorted(d.glob(f"*/{package}"))
    return roots


def package_file(package: str, path: str, *, installed_only: bool = False) -> tuple[Path, Path] | None:
    """(package root, file) of ``path`` inside an installed data package or Python package, if it exists there,
    else (unless ``installed_only``) inside the user's package folders (:func:`user_package_dirs`)."""
    roots = [share / package for share in share_dirs()]
    roots += [Path(p) / package.replace("-", "_") for p in sys.path if p]
    if not installed_only:
        roots += _user_package_roots(package)
    for root in roots:
        candidate = root / path
        if candidate.exists():
            return root, candidate
    return None


def resolve_package_path(package: str, path: str, source: str | Path, field: str) -> Path:
    """A file inside an installed data package (``example-robot-data``) or Python package.

    Raises:
        RobotSpecError: no such file, or ``path`` leads out of the package (``..``, a link).
    """
    found = package_file(package, path)
    if found is None:
        searched = [str(d) for d in share_dirs() + user_package_dirs()]
        raise RobotSpecError(
            f"no file {path!r} in package {package!r} (searched {searched}; "
            f"name the folder holding the package with --package-path or ${PACKAGE_PATH_ENV})",
            file=source,
            field=field,
        )
    root, candidate = found
    if not is_inside(candidate, [root]):
        raise RobotSpecError(f"{path!r} leads out of package {package!r}", file=source, field=field)
    return candidate
