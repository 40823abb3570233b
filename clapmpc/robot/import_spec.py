"""Writing an imported robot: ``robot.toml`` and its files, staged and checked before they appear.

Nothing is written under the robot's name unless the spec validates and both models compile;
the home is made a ready pose over the task area when it is not one.
"""

from __future__ import annotations

import math
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from clapmpc.errors import RobotSpecError
from clapmpc.robot.import_files import copy_urdf, needs_copy, package_reference, toml_value
from clapmpc.robot.importer import ImportPlan
from clapmpc.robot.model import RobotModel
from clapmpc.robot.reach import Reacher, TaskArea, ready_pose
from clapmpc.robot.spec import SPEC_FILENAME, load_spec


def write_spec(plan: ImportPlan, out_dir: Path, area: TaskArea | None = None) -> Path:
    """Write ``out_dir/<name>/robot.toml`` and return its path; nothing is written unless it works.

    A URDF outside an installed package, one with meshes MuJoCo cannot read or from
    ``--package-path``, and every attached URDF, is copied into the new folder with its meshes:
    a spec names only paths inside its folder or a package. Everything is written to a hidden
    staging folder first; only once the spec validates and both models (Pinocchio and MuJoCo)
    compile does it replace ``out_dir/<name>``. On any error the staging folder is removed and
    an existing robot of that name is left as it was.

    With ``area``, the home is checked to be a ready pose over it (:func:`ready_home`) and
    replaced by one found by IK when it is not.
    """
    if not re.fullmatch(r"[A-Za-z0-9_\-]+", plan.name):
        raise RobotSpecError("a robot name may hold only letters, digits, '_' and '-'", field="--name")
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{plan.name}.import-", dir=out_dir))
    except OSError as exc:
        raise RobotSpecError(f"cannot create a folder in {out_dir}: {exc.strerror}", field="--out") from None
    try:
        spec_file = staging / SPEC_FILENAME
        spec_file.write_text("\n".join(_spec_lines(plan, staging, [])))
        robot = RobotModel.from_spec(load_spec(spec_file))  # both models must compile
        if area is not None and ready_home(robot, plan, area):
            spec_file.write_text(_set_toml(spec_file.read_text(), "arm", "home", toml_value(plan.home)))
            RobotModel.from_spec(load_spec(spec_file))
        _swap_in(staging, out_dir / plan.name)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out_dir / plan.name / SPEC_FILENAME


READY_TILT = math.radians(25.0)  # the most a ready pose's tool may lean from pointing down


def is_ready(robot: RobotModel, q: np.ndarray, area: TaskArea, reacher: Reacher) -> bool:
    """Tool within 25° of pointing down, 10–45 cm above the table near the task area, touching nothing."""
    T = robot.tcp_pose(q)
    near = area.x[0] - 0.3 <= T[0, 3] <= area.x[1] + 0.1 and area.y[0] - 0.2 <= T[1, 3] <= area.y[1] + 0.2
    return bool(-T[2, 2] >= math.cos(READY_TILT) and 0.1 <= T[2, 3] <= 0.45 and near and reacher.free(q))


def ready_home(robot: RobotModel, plan: ImportPlan, area: TaskArea) -> bool:
    """Replace ``plan.home`` by a ready pose found by IK unless it is one; True when it changed."""
    if is_ready(robot, robot.home, area, Reacher(robot)):
        plan.notes.append("home: the tool points down above the task area")
        return False
    found = ready_pose(robot, area)
    if found is None:
        plan.notes.append(
            "home: no ready pose over the task area from this base; `clapmpc robot place "
            f"{plan.name}` proposes a base that reaches it"
        )
        return False
    plan.home = [round(float(v), 6) for v in found[0]]
    plan.notes.append(f"home: chosen by IK, the tool pointing down at {[round(float(v), 3) for v in found[1]]} m")
    return True


def _swap_in(staging: Path, folder: Path) -> None:
    """Move ``staging`` to ``folder``, replacing an earlier import there (kept until the move succeeded)."""
    old = None
    if folder.exists():
        old = folder.with_name(f".{folder.name}.replaced-{staging.name.rsplit('-', 1)[-1]}")
        folder.rename(old)
    try:
        staging.rename(folder)
    except OSError:
        if old is not None:
            old.rename(folder)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _spec_lines(plan: ImportPlan, folder: Path, copied: list[Path]) -> list[str]:
    what = plan.urdf_path.name + "".join(f" with {Path(a['file']).name}" for a in plan.attach)
    tool = {"fixed_jaw": ", a fixed-jaw tool", "flange": ", no gripper"}.get(plan.tool, "")
    lines = [f"# Imported by `clapmpc robot import` from {plan.urdf_path.name}.", f"name = {toml_value(plan.name)}",
             f"description = {toml_value(f'{len(plan.arm_joints)} joints from {what}{tool}')}", ""]  # fmt: skip
    if plan.tool != "gripper":
        lines += [f"tool = {toml_value(plan.tool)}", ""]
    lines.append("[urdf]")
    ref = None if needs_copy(plan.urdf_path) else package_reference(plan.urdf_path)
    if ref is not None:
        lines += [f"package = {toml_value(ref[0])}", f"path = {toml_value(ref[1])}"]
        srdf_ref = package_reference(plan.srdf_path) if plan.srdf_path else None
        if srdf_ref is not None and srdf_ref[0] == ref[0]:
            lines.append(f"srdf = {toml_value(srdf_ref[1])}")
    else:
        lines.append(f"file = {toml_value(copy_urdf(plan.urdf_path, folder, copied))}")
    if plan.removed:
        lines.append(f"remove = {toml_value(plan.removed)}")
    for att in plan.attach:
        rel = copy_urdf(Path(att["file"]).resolve(), folder, copied)
        lines += ["", "[[attach]]", f"file = {toml_value(rel)}", f"parent = {toml_value(att['parent'])}"]
        lines += [f"{k} = {toml_value(list(att[k]))}" for k in ("xyz", "rpy") if any(att.get(k, (0.0,)))]
    lines += [
        "",
        "[arm]",
        f"joints = {toml_value(plan.arm_joints)}",
        f"home = {toml_value(plan.home)}",
        f"velocity_limits = {toml_value(plan.velocity_limits)}",
        "",
        "[tcp]",
        f"frame = {toml_value(plan.tcp_frame)}",
    ]
    if plan.tcp_xyz != (0.0, 0.0, 0.0) or plan.tcp_rpy != (0.0, 0.0, 0.0):
        lines += [f"xyz = {toml_value(list(plan.tcp_xyz))}", f"rpy = {toml_value(list(plan.tcp_rpy))}"]
    if plan.gripper is not None:
        lines += ["", "[gripper]"] + [f"{k} = {toml_value(v)}" for k, v in plan.gripper.items()]
    lines += ["", "[collision]", "disabled_pairs = ["]
    lines += [f"  {toml_value(list(p))}," for p in plan.disabled_pairs]
    return [*lines, "]", ""]


def _set_toml(text: str, table: str, key: str, value: str) -> str:
    """``text`` with ``key = value`` set in ``[table]`` (the table appended when missing)."""
    head = re.search(rf"^\[{re.escape(table)}\][ \t]*(#.*)?$", text, flags=re.M)
    if head is None:
        return text.rstrip("\n") + f"\n\n[{table}]\n{key} = {value}\n"
    nxt = re.search(r"^\[", text[head.end() :], flags=re.M)
    end = head.end() + (nxt.start() if nxt else len(text) - head.end())
    body = text[head.end() : end]
    line = re.compile(rf"^{re.escape(key)}\s*=\s*(\[[^\]]*\]|[^\n#]*)", flags=re.M)
    body = line.sub(f"{key} = {value}", body, count=1) if line.search(body) else f"\n{key} = {value}" + body
    return text[: head.end()] + body + text[end:]


def place_robot(spec_path: Path, area: TaskArea) -> tuple[tuple[float, float, float], float, list[float] | None]:
    """Write the base that reaches ``area`` (and a ready home from it) into the spec; (xyz, fraction reached, home).

    The spec is rewritten only if the result still validates and compiles.
    """
    from clapmpc.robot.reach import propose_base

    robot = RobotModel.from_spec(load_spec(spec_path))
    xyz, _yaw, fraction = propose_base(robot, area)
    text = spec_path.read_text()
    text = _set_toml(text, "base", "xyz", toml_value(list(xyz)))
    text = _set_toml(text, "base", "rpy", toml_value([0.0, 0.0, 0.0]))
    home = None
    tmp = spec_path.with_name(f".{spec_path.name}.place")
    try:
        tmp.write_text(text)
        moved = RobotModel.from_spec(load_spec(tmp))
        found = ready_pose(moved, area)
        if found is not None:
            home = [round(float(v), 6) for v in found[0]]
            tmp.write_text(_set_toml(text, "arm", "home", toml_value(home)))
            RobotModel.from_spec(load_spec(tmp))
        tmp.replace(spec_path)
    finally:
        tmp.unlink(missing_ok=True)
    return xyz, fraction, home


__all__ = ["is_ready", "place_robot", "ready_home", "write_spec"]
