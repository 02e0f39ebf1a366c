"""The flying parallel-jaw gripper: a Franka-Hand-like palm and two fingers.

Frame (the kit's gripper convention): local x is the approach direction (palm toward the
fingertips), local y the finger axis (the fingers open along +-y), z = x cross y. The palm link's
origin is the flange, the back of the palm; the tool centre point (TCP) is the fingertip centre,
``GripperSpec.tcp_offset`` ahead of it along x.

Actuation: the palm hangs from the world on a D6 joint (three prismatic axes along world x, y,
z, then three revolute axes about x, y, z, so ``R = Rx(a) Ry(b) Rz(c)``) whose six coordinates are
position-driven with bounded effort. We chose a force-limited drive over a kinematic root: a
kinematic gripper has infinite strength, so pressing an object into the ground or into the other
gripper makes the contact solver explode or tunnel, whereas a drive behaves like a robot arm under
impedance control, stalls against what it cannot move, and keeps contact forces plausible. The
palm's weight is cancelled by MuJoCo gravity compensation, so the drive only fights contacts.
Each finger is a prismatic link on the palm, position-driven with a force limit (``finger_force``,
20 N: the Franka Hand allows 70 N, which tilts buckets more and presses 2.8 mm into thin walls).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import newton
import warp as wp

from dualwarp.tasks.protocol import HAND_FINGER_LENGTH, HAND_PALM_LENGTH, HAND_PALM_THICKNESS, HAND_PALM_WIDTH


@dataclass
class GripperSpec:
    """Dimensions [m], masses [kg] and drive gains of one flying gripper (Franka Hand values)."""

    palm_length: float = HAND_PALM_LENGTH
    """Flange to finger base along the approach axis [m]."""
    palm_width: float = HAND_PALM_WIDTH
    """Palm extent along the finger axis [m]."""
    palm_thickness: float = HAND_PALM_THICKNESS
    """Palm extent along z [m]."""
    palm_mass: float = 0.73
    finger_length: float = HAND_FINGER_LENGTH
    """Finger extent along the approach axis [m] (palm_length + finger_length = Franka's 0.1034 m)."""
    finger_width: float = 0.02
    """Finger extent along the finger axis [m]."""
    finger_thickness: float = 0.02
    finger_mass: float = 0.015
    finger_travel: float = 0.04
    """Travel of each finger [m]: maximum opening 0.08 m."""
    finger_force: float = 20.0
    """Finger drive effort limit [N] (the Franka Hand holds 70 N continuously; 20 N lifts a 1.5 kg
    object between four fingers at friction 0.5, and keeps contact penetration small)."""
    finger_ke: float = 2000.0
    """Finger drive stiffness [N/m]."""
    finger_kd: float = 100.0
    """Finger drive damping [N s/m]: closing speed saturates near finger_force / finger_kd = 0.2 m/s
    (the Franka Hand closes at 0.1 m/s), slow enough that a finger never tunnels through a thin wall."""
    armature_finger: float = 0.5
    """Finger drive armature [kg]: the effective mass that gives finger contacts their stiffness."""
    linear_ke: float = 4000.0
    """Palm position drive stiffness [N/m]."""
    linear_kd: float = 120.0
    linear_force: float = 120.0
    """Palm force limit per axis [N]."""
    angular_ke: float = 300.0
    """Palm orientation drive stiffness [N m/rad]."""
    angular_kd: float = 4.0
    angular_torque: float = 30.0
    armature_linear: float = 0.1
    armature_angular: float = 0.01
    friction: float = 1.0
    """Finger and palm friction coefficient (rubber-like pads)."""

    @property
    def tcp_offset(self) -> float:
        """Flange to fingertip distance along the approach axis [m]."""
        return self.palm_length + self.finger_length

    def scaled(self, factor: float) -> GripperSpec:
        """This gripper with every length (:data:`SCALED_LENGTHS`) times ``factor``: a physics
        profile's ``gripper_scale``. Masses, forces and gains stay (the released code's URDF scale
        scales the geometry), so a larger hand is as strong and as heavy."""
        if not factor > 0.0:
            raise ValueError(f"GripperSpec.scaled: factor must be > 0, got {factor}")
        if factor == 1.0:
            return self
        return replace(self, **{name: factor * getattr(self, name) for name in SCALED_LENGTHS})


SCALED_LENGTHS = ("palm_length", "palm_width", "palm_thickness", "finger_length", "finger_width",
                  "finger_thickness", "finger_travel")
"""The lengths [m] of :class:`GripperSpec` that :meth:`GripperSpec.scaled` multiplies."""


@dataclass
class GripperHandles:
    """Indices (within the builder) of one gripper's bodies, joints and shapes."""

    palm: int
    fingers: tuple[int, int]
    joints: tuple[int, int, int]
    """(D6 palm joint, finger 1 joint, finger 2 joint)."""
    shapes: list[int] = field(default_factory=list)


def add_gripper(builder: newton.ModelBuilder, spec: GripperSpec, *, label: str) -> GripperHandles:
    """Add one flying gripper to ``builder`` (its D6 joint at the world origin, q = 0)."""
    # Masses come from shape densities, so that Newton computes consistent inertia tensors.
    palm_volume = spec.palm_length * spec.palm_width * spec.palm_thickness
    finger_volume = spec.finger_length * spec.finger_width * spec.finger_thickness
    cfg = newton.ModelBuilder.ShapeConfig(mu=spec.friction, density=spec.palm_mass / palm_volume)
    finger_cfg = newton.ModelBuilder.ShapeConfig(mu=spec.friction, density=spec.finger_mass / finger_volume)
    gravcomp = {"mujoco:gravcomp": 1.0}
    palm = builder.add_link(label=f"{label}/palm", custom_attributes=gravcomp)
    shapes = [
        builder.add_shape_box(
            palm,
            xform=wp.transform((0.5 * spec.palm_length, 0.0, 0.0), wp.quat_identity()),
            hx=0.5 * spec.palm_length,
            hy=0.5 * spec.palm_width,
            hz=0.5 * spec.palm_thickness,
            cfg=cfg,
            label=f"{label}/palm_box",
        )
    ]
    lin = dict(
        target_ke=spec.linear_ke,
        target_kd=spec.linear_kd,
        effort_limit=spec.linear_force,
        armature=spec.armature_linear,
        actuator_mode=newton.JointTargetMode.POSITION,
    )
    ang = dict(
        target_ke=spec.angular_ke,
        target_kd=spec.angular_kd,
        effort_limit=spec.angular_torque,
        armature=spec.armature_angular,
        actuator_mode=newton.JointTargetMode.POSITION,
    )
    dof = newton.ModelBuilder.JointDofConfig
    d6 = builder.add_joint_d6(
        -1,
        palm,
        linear_axes=[dof(axis=a, **lin) for a in (newton.Axis.X, newton.Axis.Y, newton.Axis.Z)],
        angular_axes=[dof(axis=a, **ang) for a in (newton.Axis.X, newton.Axis.Y, newton.Axis.Z)],
        label=f"{label}/drive",
    )
    fingers = []
    finger_joints = []
    for side in (1.0, -1.0):
        name = "finger_pos" if side > 0 else "finger_neg"
        finger = builder.add_link(label=f"{label}/{name}", custom_attributes=gravcomp)
        shapes.append(
            builder.add_shape_box(
                finger,
                xform=wp.transform(
                    (0.5 * spec.finger_length, side * 0.5 * spec.finger_width, 0.0), wp.quat_identity()
                ),
                hx=0.5 * spec.finger_length,
                hy=0.5 * spec.finger_width,
                hz=0.5 * spec.finger_thickness,
                cfg=finger_cfg,
                label=f"{label}/{name}_box",
            )
        )
        joint = builder.add_joint_prismatic(
            palm,
            finger,
            axis=(0.0, side, 0.0),
            parent_xform=wp.transform((spec.palm_length, 0.0, 0.0), wp.quat_identity()),
            limit_lower=0.0,
            limit_upper=spec.finger_travel,
            target_ke=spec.finger_ke,
            target_kd=spec.finger_kd,
            effort_limit=spec.finger_force,
            armature=spec.armature_finger,
            actuator_mode=newton.JointTargetMode.POSITION,
            label=f"{label}/{name}_joint",
        )
        fingers.append(finger)
        finger_joints.append(joint)
    # The two fingers of one hand touch when closed on nothing; that contact is not physics we want.
    builder.add_shape_collision_filter_pair(shapes[1], shapes[2])
    builder.add_articulation([d6, *finger_joints], label=label)
    return GripperHandles(
        palm=palm, fingers=(fingers[0], fingers[1]), joints=(d6, *finger_joints), shapes=shapes
    )
