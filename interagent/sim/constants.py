"""Names and sizes of the humanoid, in one place (body, joint and actuator order)."""

from pathlib import Path

HUMANOID_XML = Path(__file__).with_name("humanoid.xml")

PHYSICS_HZ = 120
CONTROL_HZ = 30
SUBSTEPS = PHYSICS_HZ // CONTROL_HZ  # physics steps per control step
N_AGENTS = 2

# The 15 bodies ("joints" in the paper, J = 15), pelvis first, in MJCF tree order.
BODY_NAMES = (
    "pelvis",
    "torso",
    "head",
    "right_upper_arm",
    "right_lower_arm",
    "right_hand",
    "left_upper_arm",
    "left_lower_arm",
    "left_hand",
    "right_thigh",
    "right_shin",
    "right_foot",
    "left_thigh",
    "left_shin",
    "left_foot",
)
N_BODIES = len(BODY_NAMES)
BODY_INDEX = {name: i for i, name in enumerate(BODY_NAMES)}

# The 28 actuated hinges, in qpos order (= actuator order = action order).
DOF_NAMES = (
    "abdomen_y", "abdomen_x", "abdomen_z",
    "neck_y", "neck_x", "neck_z",
    "right_shoulder_y", "right_shoulder_x", "right_shoulder_z", "right_elbow",
    "left_shoulder_y", "left_shoulder_x", "left_shoulder_z", "left_elbow",
    "right_hip_y", "right_hip_x", "right_hip_z", "right_knee",
    "right_ankle_y", "right_ankle_x", "right_ankle_z",
    "left_hip_y", "left_hip_x", "left_hip_z", "left_knee",
    "left_ankle_y", "left_ankle_x", "left_ankle_z",
)  # fmt: skip
N_DOF = len(DOF_NAMES)
DOF_INDEX = {name: i for i, name in enumerate(DOF_NAMES)}

QPOS_PER_AGENT = 7 + N_DOF  # free root (xyz + wxyz quaternion) + hinges
QVEL_PER_AGENT = 6 + N_DOF

# Sizes of the paper's representations (Eq. "state", Eq. "FIG extra").
PROPRIO_DIM = 1 + (N_BODIES - 1) * 3 + N_BODIES * 6 + N_BODIES * 3 + N_BODIES * 3  # 223
FIG_EDGES = N_BODIES * N_BODIES  # 225
ACTION_DIM = N_DOF

AGENT_PREFIXES = ("a0_", "a1_")
AGENT_RGBA = ((0.30, 0.55, 0.85, 1.0), (0.90, 0.55, 0.25, 1.0))
