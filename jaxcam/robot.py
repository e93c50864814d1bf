"""Robot descriptions: YAML + URDF/MJCF -> a self-contained MjModel -> KinTree.

Everything here runs once, at parse time, in NumPy. The YAML (see
``configs/robots/talos.yaml``) names the model file, the root body, each
foot's body and sole rectangle, the six joints of each leg, the nominal
posture and the joint limits. :func:`load_robot` then

1. compiles the URDF/MJCF with MuJoCo (``MjSpec``), adding a free joint on the
   root body when the file has none, a floor, one box sole per foot (the only
   geoms that collide), a site at each sole centre, the armature and one
   torque actuator (``motor``) per hinge joint;
2. reads the static tree of that MjModel into :class:`jaxcam.kinematics.KinTree`
   (the pytree the JAX kinematics run on), so MuJoCo C, MJX and our JAX code
   all see one and the same model.

Conventions (MuJoCo's): qpos = [base position (world), base quaternion wxyz,
hinge angles]; qvel = [base linear velocity of the root-body origin in the
world frame, base angular velocity in the root-body frame, hinge rates].
"""

from __future__ import annotations

import dataclasses
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import yaml

from jaxcam.kinematics import KinTree, kin_tree_from_mj_model

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
ROBOT_CONFIG_DIR = CONFIG_DIR / "robots"
SIDES = ("left", "right")
CONTACT_SOLREF = (0.005, 1.0)
"""MuJoCo solref (time constant s, damping ratio) of the soles' and the floor's
contacts: rubber soles on a hard floor, stiffer than MuJoCo's default 0.02 s
(2.5 steps of the rollouts' 2 ms, above MuJoCo's stability bound of two). At
0.02 s a loaded sole creeps: on the sweep gait at 0.3 m in 0.7 s (CAM-aware)
the soles slid 17 mm over the walk in MJX, 5.7 mm at 0.005 s."""


class RobotConfigError(ValueError):
    """A robot description that cannot be built; the message names the field."""


def example_robot_data_dir() -> Path:
    """Folder of example-robot-data's robots inside site-packages (cmeel layout)."""
    import importlib.util
    import sysconfig

    candidates = [Path(sysconfig.get_paths()["purelib"])]
    spec = importlib.util.find_spec("cmeel")
    if spec is not None and spec.origin:
        candidates.append(Path(spec.origin).parent.parent)
    for base in candidates:
        p = base / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if p.is_dir():
            return p
    raise RobotConfigError(
        "source.package: example-robot-data is not installed "
        "(pip install example-robot-data); its robots folder was not found"
    )


@dataclasses.dataclass(frozen=True)
class Foot:
    """One foot: its body, the sole frame (a site) and the sole rectangle.

    ``sole_center`` is the sole-plane centre in the body frame (m); the sole
    frame has the body's orientation. ``half_size`` is the rectangle's
    half-extent (x, y) in m.
    """

    side: str
    body: str
    site: str
    sole_center: tuple[float, float, float]
    half_size: tuple[float, float]
    thickness: float


@dataclasses.dataclass(frozen=True)
class Robot:
    """A loaded robot: the MjModel, the JAX tree and the index maps.

    Attributes:
      name: robot name from the YAML.
      mj_model: the self-contained MjModel (floor, soles, actuators).
      kin: :class:`KinTree`, the pytree the JAX kinematics take.
      feet: left and right :class:`Foot`.
      leg_joints: joint names of each leg, hip to ankle (6 each).
      leg_qpos_idx / leg_dof_idx: (2, 6) int arrays, left row first.
      free_joints: names of all other hinge joints (the paper's q_f).
      q_nominal: (nq,) the nominal posture (Talos: SRDF half-sitting), base
        placed so that both soles are on z = 0.
      qvel_max / qacc_max: (nv,) joint velocity / acceleration limits (inf on
        the free-joint dofs). An acceleration limit given as ``from_effort``
        is derived: ``effort / M_dd(q_nominal)``, the acceleration the joint's
        motor alone gives the bodies it moves (all other joints and the base
        held, gravity aside), an upper bound on what the joint can do.
      effort_max: (nv,) the motors' torque limits (URDF ``effort``; inf on the
        free-joint dofs).
      friction: Coulomb friction coefficient mu between the soles and the floor.
      source: the resolved path of the model file.
    """

    name: str
    mj_model: mujoco.MjModel
    kin: KinTree
    feet: tuple[Foot, Foot]
    leg_joints: tuple[tuple[str, ...], tuple[str, ...]]
    leg_qpos_idx: np.ndarray
    leg_dof_idx: np.ndarray
    free_joints: tuple[str, ...]
    q_nominal: np.ndarray
    qvel_max: np.ndarray
    qacc_max: np.ndarray
    effort_max: np.ndarray
    friction: float
    source: str
    config: dict[str, Any]

    @property
    def mass(self) -> float:
        return float(self.mj_model.body_subtreemass[1])

    @property
    def nq(self) -> int:
        return int(self.mj_model.nq)

    @property
    def nv(self) -> int:
        return int(self.mj_model.nv)

    def site_id(self, name: str) -> int:
        return mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_SITE, name)

    def to_xml(self) -> str:
        """The self-contained MJCF of this exact model (MjSpec.to_xml)."""
        return self._spec_xml

    _spec_xml: str = dataclasses.field(default="", repr=False)


# ----------------------------------------------------------------------------
# YAML parsing and checks
# ----------------------------------------------------------------------------


def _require(cfg: dict, key: str, where: str):
    if key not in cfg or cfg[key] is None:
        raise RobotConfigError(f"{where}{key}: missing (required)")
    return cfg[key]


def _vec(value, n: int, field: str, positive: bool = False) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as e:
        raise RobotConfigError(f"{field}: {value!r} is not a list of {n} numbers") from e
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise RobotConfigError(f"{field}: {value!r} must be {n} finite numbers")
    if positive and np.any(arr <= 0):
        raise RobotConfigError(f"{field}: {value!r} must be > 0 (allowed range (0, inf))")
    return tuple(float(a) for a in arr)


def contact_friction(cfg: dict) -> float:
    """The YAML's ``friction`` (mu, soles on the floor), checked."""
    try:
        mu = float(cfg.get("friction", 1.0))
    except (TypeError, ValueError) as e:
        raise RobotConfigError(f"friction: {cfg.get('friction')!r} is not a number") from e
    if not 0.0 < mu <= 5.0:
        raise RobotConfigError(f"friction: {mu} is outside the allowed range (0, 5]")
    return mu


def resolve_config_path(name_or_path: str | os.PathLike) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise RobotConfigError(f"robot: file {str(p)!r} does not exist")
        return p
    q = ROBOT_CONFIG_DIR / f"{name_or_path}.yaml"
    if not q.exists():
        known = ", ".join(builtin_robot_names())
        raise RobotConfigError(f"robot: {name_or_path!r} is no built-in robot ({known}) nor a YAML path")
    return q


def builtin_robot_names() -> list[str]:
    return sorted(p.stem for p in ROBOT_CONFIG_DIR.glob("*.yaml"))


def _model_file(cfg: dict, yaml_dir: Path) -> tuple[Path, Path | None]:
    src = _require(cfg, "source", "")
    if not isinstance(src, dict):
        raise RobotConfigError("source: must be a mapping with 'file' (and 'package' or a path)")
    rel = _require(src, "file", "source.")
    if src.get("package"):
        if src["package"] != "example-robot-data":
            raise RobotConfigError(
                f"source.package: {src['package']!r} unsupported (allowed: example-robot-data, or omit it and give a path)"
            )
        base = example_robot_data_dir()
    else:
        base = yaml_dir
    path = (base / rel).resolve()
    if not path.exists():
        raise RobotConfigError(f"source.file: {str(path)!r} does not exist")
    srdf = None
    if src.get("srdf"):
        srdf = (base / src["srdf"]).resolve()
        if not srdf.exists():
            raise RobotConfigError(f"source.srdf: {str(srdf)!r} does not exist")
    return path, srdf


FROM_EFFORT = "from_effort"


def _acceleration_limit(value, field: str) -> float:
    """An acceleration limit of the YAML: a positive number (rad/s^2), or
    ``from_effort`` (returned as nan, derived once the model is built)."""
    if value == FROM_EFFORT:
        return float("nan")
    try:
        v = float(value)
    except (TypeError, ValueError) as e:
        raise RobotConfigError(f"{field}: {value!r} must be a number > 0 or {FROM_EFFORT!r}") from e
    if not v > 0:
        raise RobotConfigError(f"{field}: {v} must be > 0 (rad/s^2) or {FROM_EFFORT!r}")
    return v


def _urdf_velocity_limits(urdf_text: str) -> dict[str, float]:
    """Joint velocity limits (<limit velocity=...>) of a URDF; MjModel drops them."""
    out = {}
    root = ET.fromstring(urdf_text)
    for j in root.iter("joint"):
        lim = j.find("limit")
        if lim is not None and lim.get("velocity") is not None:
            v = float(lim.get("velocity"))
            if v > 0:
                out[j.get("name")] = v
    return out


def _srdf_posture(srdf: Path, state: str) -> dict[str, float]:
    root = ET.parse(srdf).getroot()
    for gs in root.iter("group_state"):
        if gs.get("name") == state:
            out = {}
            for j in gs.iter("joint"):
                vals = [float(v) for v in j.get("value").split()]
                if len(vals) == 1:
                    out[j.get("name")] = vals[0]
            return out
    raise RobotConfigError(f"source.posture: SRDF {srdf.name} has no group_state {state!r}")


# ----------------------------------------------------------------------------
# MjSpec construction
# ----------------------------------------------------------------------------

_COMPILER = (
    '<mujoco><compiler strippath="false" discardvisual="true" '
    'balanceinertia="false" autolimits="true"/></mujoco>'
)


def _load_spec(path: Path) -> tuple[mujoco.MjSpec, str]:
    text = path.read_text()
    if path.suffix.lower() == ".urdf":
        # Meshes named package://example-robot-data/robots/... live beside us.
        if "package://example-robot-data/robots/" in text:
            text = text.replace(
                "package://example-robot-data/robots/", str(example_robot_data_dir()) + "/"
            )
        text = re.sub(r"(<robot[^>]*>)", r"\1" + _COMPILER, text, count=1)
        spec = mujoco.MjSpec.from_string(text)
        spec.meshdir = str(path.parent)
    else:
        spec = mujoco.MjSpec.from_file(str(path))
    return spec, text


def _build_spec(cfg: dict, path: Path, friction: float) -> tuple[mujoco.MjSpec, str, list[Foot]]:
    spec, text = _load_spec(path)
    names = {b.name for b in spec.bodies}
    root_name = _require(cfg, "root_body", "")
    if root_name not in names:
        raise RobotConfigError(f"root_body: the model has no body {root_name!r}")
    root = spec.body(root_name)
    if not any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in root.joints):
        if len(root.joints):
            raise RobotConfigError(f"root_body: {root_name!r} already has a non-free joint")
        root.add_freejoint(name="root")

    # Collisions: only the box soles touch anything. Mesh geoms are removed so
    # that the model is self-contained (inertias come from <inertial>).
    for g in list(spec.geoms):
        spec.delete(g)
    for m in list(spec.meshes):
        spec.delete(m)

    feet_cfg = _require(cfg, "feet", "")
    feet = []
    for side in SIDES:
        fc = _require(feet_cfg, side, "feet.")
        where = f"feet.{side}."
        body = _require(fc, "body", where)
        if body not in names:
            raise RobotConfigError(f"{where}body: the model has no body {body!r}")
        center = _vec(_require(fc, "sole_center", where), 3, where + "sole_center")
        half = _vec(_require(fc, "sole_half_size", where), 2, where + "sole_half_size", positive=True)
        thick = float(fc.get("sole_thickness", 0.01))
        if not thick > 0:
            raise RobotConfigError(f"{where}sole_thickness: {thick} must be > 0")
        site = f"{side}_sole"
        b = spec.body(body)
        b.add_site(name=site, pos=list(center), size=[half[0], half[1], 1e-3], type=mujoco.mjtGeom.mjGEOM_BOX)
        b.add_geom(
            name=f"{side}_sole_box",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[half[0], half[1], 0.5 * thick],
            pos=[center[0], center[1], center[2] + 0.5 * thick],
            contype=1,
            conaffinity=0,
            condim=3,
            friction=[friction, 0.005, 0.0001],
            solref=list(CONTACT_SOLREF),
            mass=0.0,
            density=0.0,
        )
        feet.append(Foot(side, body, site, center, half, thick))

    spec.worldbody.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], contype=0, conaffinity=1,
        friction=[friction, 0.005, 0.0001],  # MuJoCo takes the larger of two geoms' coefficients: both mu
        solref=list(CONTACT_SOLREF),
    )
    armature = float(cfg.get("armature", 0.0))
    if armature < 0:
        raise RobotConfigError(f"armature: {armature} must be >= 0")
    for j in spec.joints:
        if j.type == mujoco.mjtJoint.mjJNT_HINGE:
            j.armature = armature
    return spec, text, feet


def _add_motors(spec: mujoco.MjSpec, model: mujoco.MjModel, default_torque: float) -> None:
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        name = model.joint(j).name
        lo, hi = model.jnt_actfrcrange[j]
        limit = float(hi) if model.jnt_actfrclimited[j] and hi > 0 else default_torque
        spec.add_actuator(
            name=name,
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrlrange=[-limit, limit],
            ctrllimited=True,
        )


# ----------------------------------------------------------------------------
# load_robot
# ----------------------------------------------------------------------------


def load_robot(name_or_yaml_path: str | os.PathLike = "talos") -> Robot:
    """Load a built-in robot (``"talos"``, ``"g1"``) or a user's YAML file."""
    cfg_path = resolve_config_path(name_or_yaml_path)
    cfg = yaml.safe_load(cfg_path.read_text())
    if not isinstance(cfg, dict):
        raise RobotConfigError(f"{cfg_path}: not a YAML mapping")
    return robot_from_config(cfg, cfg_path.parent)


def robot_from_config(cfg: dict, yaml_dir: Path | str = ".") -> Robot:
    yaml_dir = Path(yaml_dir)
    name = str(_require(cfg, "name", ""))
    path, srdf = _model_file(cfg, yaml_dir)
    friction = contact_friction(cfg)
    spec, text, feet = _build_spec(cfg, path, friction)
    model0 = spec.compile()
    _add_motors(spec, model0, float(cfg.get("default_torque_limit", 100.0)))
    spec.compile()
    # The model is compiled from its own MJCF, so that to_xml() (what plan.npz
    # and MJX load) is exactly the model used: the XML writer rounds masses
    # and inertias (1e-5 kg on Talos), a direct spec.compile() would not.
    xml = spec.to_xml()
    model = mujoco.MjModel.from_xml_string(xml)

    joint_names = {model.joint(j).name: j for j in range(model.njnt)}
    legs_cfg = _require(cfg, "legs", "")
    legs = []
    for side in SIDES:
        lj = _require(legs_cfg, side, "legs.")
        if not isinstance(lj, (list, tuple)) or len(lj) != 6:
            n = len(lj) if isinstance(lj, (list, tuple)) else lj
            raise RobotConfigError(f"legs.{side}: a leg needs exactly 6 joints, got {n}")
        for jn in lj:
            if jn not in joint_names:
                raise RobotConfigError(f"legs.{side}: the model has no joint {jn!r}")
            if model.jnt_type[joint_names[jn]] != mujoco.mjtJoint.mjJNT_HINGE:
                raise RobotConfigError(f"legs.{side}: joint {jn!r} is not a hinge")
        legs.append(tuple(lj))
    leg_set = set(legs[0]) | set(legs[1])
    if len(leg_set) != 12:
        raise RobotConfigError("legs: the left and right legs share a joint")
    free_joints = tuple(
        model.joint(j).name
        for j in range(model.njnt)
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and model.joint(j).name not in leg_set
    )
    leg_qpos_idx = np.array([[model.jnt_qposadr[joint_names[j]] for j in leg] for leg in legs])
    leg_dof_idx = np.array([[model.jnt_dofadr[joint_names[j]] for j in leg] for leg in legs])

    # Limits. MjModel keeps position limits; velocity limits come from the
    # URDF (<limit velocity>) or the YAML; accelerations from the YAML.
    lim_cfg = cfg.get("limits", {}) or {}
    vel_default = float(lim_cfg.get("velocity_default", 10.0))
    acc_default = _acceleration_limit(lim_cfg.get("acceleration_default", FROM_EFFORT), "limits.acceleration_default")
    if not vel_default > 0:
        raise RobotConfigError(f"limits.velocity_default: {vel_default} must be > 0")
    urdf_vel = _urdf_velocity_limits(text) if path.suffix.lower() == ".urdf" else {}
    vel_over = lim_cfg.get("velocity", {}) or {}
    acc_over = lim_cfg.get("acceleration", {}) or {}
    for fld, over in (("limits.velocity", vel_over), ("limits.acceleration", acc_over)):
        for jn, v in over.items():
            if jn not in joint_names:
                raise RobotConfigError(f"{fld}: the model has no joint {jn!r}")
            if fld == "limits.acceleration":
                _acceleration_limit(v, f"{fld}.{jn}")
            elif not float(v) > 0:
                raise RobotConfigError(f"{fld}.{jn}: {v} must be > 0")
    qvel_max = np.full(model.nv, np.inf)
    qacc_max = np.full(model.nv, np.inf)
    for jn, j in joint_names.items():
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        d = model.jnt_dofadr[j]
        qvel_max[d] = float(vel_over.get(jn, urdf_vel.get(jn, vel_default)))
        over = acc_over.get(jn)
        qacc_max[d] = acc_default if over is None else _acceleration_limit(over, "")  # nan: from_effort, below
    effort_max = np.full(model.nv, np.inf)
    for a in range(model.nu):
        effort_max[model.jnt_dofadr[model.actuator_trnid[a, 0]]] = float(model.actuator_ctrlrange[a, 1])

    # Nominal posture: SRDF group_state and/or YAML values, base on the floor.
    posture: dict[str, float] = {}
    src = cfg["source"]
    if srdf is not None and src.get("posture"):
        posture.update(_srdf_posture(srdf, src["posture"]))
    for jn, v in (cfg.get("nominal_posture", {}) or {}).items():
        if jn not in joint_names:
            raise RobotConfigError(f"nominal_posture: the model has no joint {jn!r}")
        posture[jn] = float(v)
    q_nominal = model.qpos0.copy()
    for jn, v in posture.items():
        j = joint_names.get(jn)
        if j is not None and model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            q_nominal[model.jnt_qposadr[j]] = v
    q_nominal[:3] = 0.0
    q_nominal[3:7] = (1.0, 0.0, 0.0, 0.0)
    data = mujoco.MjData(model)
    data.qpos[:] = q_nominal
    mujoco.mj_kinematics(model, data)
    sole_z = [data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f.site)] for f in feet]
    q_nominal[0] = -0.5 * (sole_z[0][0] + sole_z[1][0])
    q_nominal[1] = -0.5 * (sole_z[0][1] + sole_z[1][1])
    q_nominal[2] = -0.5 * (sole_z[0][2] + sole_z[1][2])

    derive = np.isnan(qacc_max)
    if derive.any():  # from_effort: effort / M_dd at the nominal posture (the Robot docstring)
        data.qpos[:] = q_nominal
        mujoco.mj_forward(model, data)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, M)
        qacc_max[derive] = effort_max[derive] / np.diag(M)[derive]

    kin = kin_tree_from_mj_model(model)
    return Robot(
        name=name,
        mj_model=model,
        kin=kin,
        feet=(feet[0], feet[1]),
        leg_joints=(legs[0], legs[1]),
        leg_qpos_idx=leg_qpos_idx,
        leg_dof_idx=leg_dof_idx,
        free_joints=free_joints,
        q_nominal=q_nominal,
        qvel_max=qvel_max,
        qacc_max=qacc_max,
        effort_max=effort_max,
        friction=friction,
        source=str(path),
        config=cfg,
        _spec_xml=xml,
    )
