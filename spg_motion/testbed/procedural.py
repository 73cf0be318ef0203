"""Procedural motion standing in for HumanML3D: an 18-joint skeleton doing six actions (download-free).

Clips are built by forward kinematics from smooth joint angles (gait cycles, bumps and a little
low-frequency noise), grounded so that the lowest foot joint sits on y = 0, and moved through the
world by anchoring the lowest foot joint while it touches the ground (so stance feet do not skate).
Frame 0 is canonical: root at x = z = 0, heading +z. All arrays are numpy; outputs are float32.
``SKELETON`` describes the skeleton for ``spg_motion.testbed.features`` (113 features per frame).

Clips have variable lengths (``MIN_FRAMES`` to ``FRAMES``, 1.5 to 3 s): ``dataset`` returns them
encoded, padded to ``FRAMES`` with zero features, with their ``lengths``.
"""

from typing import Dict, Tuple

import numpy as np

from spg_motion.testbed.features import Skeleton, encode_padded, yaw as _yaw

FPS = 20
FRAMES = 60  # 3 s: the longest clip, the padded length
MIN_FRAMES = 30  # 1.5 s: the shortest clip
JOINTS = (
    "pelvis",
    "spine",
    "neck",
    "head",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "l_hip",
    "l_knee",
    "l_ankle",
    "l_toe",
    "r_hip",
    "r_knee",
    "r_ankle",
    "r_toe",
)
PARENTS = (-1, 0, 1, 2, 1, 4, 5, 1, 7, 8, 0, 10, 11, 12, 0, 14, 15, 16)
FEET = (12, 13, 16, 17)  # l_ankle, l_toe, r_ankle, r_toe
ACTIONS = ("walk", "run", "jump", "wave", "turn", "kick")
J = len(JOINTS)

# Bone offsets from the parent in the body frame (m): y up, +z forward, +x to the left.
OFFSETS = np.array(
    [
        [0.0, 0.0, 0.0],  # pelvis
        [0.0, 0.24, 0.0],  # spine
        [0.0, 0.26, 0.0],  # neck
        [0.0, 0.14, 0.02],  # head
        [0.18, 0.24, 0.0],  # l_shoulder (child of spine)
        [0.0, -0.28, 0.0],  # l_elbow
        [0.0, -0.25, 0.0],  # l_wrist
        [-0.18, 0.24, 0.0],  # r_shoulder
        [0.0, -0.28, 0.0],  # r_elbow
        [0.0, -0.25, 0.0],  # r_wrist
        [0.09, -0.06, 0.0],  # l_hip
        [0.0, -0.41, 0.0],  # l_knee
        [0.0, -0.40, 0.0],  # l_ankle
        [0.0, -0.07, 0.13],  # l_toe
        [-0.09, -0.06, 0.0],  # r_hip
        [0.0, -0.41, 0.0],  # r_knee
        [0.0, -0.40, 0.0],  # r_ankle
        [0.0, -0.07, 0.13],  # r_toe
    ]
)
# Angle channels (rad). Left/right pairs share sign conventions (abduction is outward on both sides).
DOFS = (
    "spine_lean",
    "spine_twist",
    "spine_side",
    "head_nod",
    "l_sh_flex",
    "l_sh_abd",
    "l_elbow",
    "l_elbow_z",
    "r_sh_flex",
    "r_sh_abd",
    "r_elbow",
    "r_elbow_z",
    "l_hip_flex",
    "l_hip_abd",
    "l_knee",
    "l_ankle",
    "r_hip_flex",
    "r_hip_abd",
    "r_knee",
    "r_ankle",
)
LEG = -(OFFSETS[11, 1] + OFFSETS[12, 1])  # hip to ankle, 0.81 m
BODY_SCALE = 0.08  # per-clip body size factor in [1 - 0.08, 1 + 0.08]
GRAVITY = 9.81
SPLITS = {"train": (6000, 0), "val": (1200, 2), "test": (1200, 1)}  # (clips, seed)

Angles = Dict[str, np.ndarray]

# The feature encoding's view of the skeleton: the ankles stand 7 cm up on a flat foot, the toes
# on the ground (contacts: within 5 cm of that, features.CONTACT_MARGIN).
SKELETON = Skeleton(JOINTS, PARENTS, FEET, (10, 14), (0.07, 0.0, 0.07, 0.0), float(FPS))
N_FEATURES = SKELETON.n_features  # 113


# ---------------------------------------------------------------- small helpers


def _u(rng: np.random.RandomState, lo: float, hi: float, m: int) -> np.ndarray:
    """Uniform draws [m, 1], to broadcast against time [1, T]."""
    return rng.uniform(lo, hi, size=(m, 1))


def _bump(t: np.ndarray, start: np.ndarray, dur: np.ndarray) -> np.ndarray:
    """sin^2 window: 0 outside [start, start + dur], peak 1 in the middle; C1 smooth."""
    s = np.clip((t - start) / dur, 0.0, 1.0)
    return np.sin(np.pi * s) ** 2


def _ramp(t: np.ndarray, start: np.ndarray, dur: np.ndarray) -> np.ndarray:
    """Smoothstep from 0 (before start) to 1 (after start + dur)."""
    s = np.clip((t - start) / dur, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _hermite(s, p0, p1, m0, m1):
    """Cubic Hermite curve at s in [0, 1] from p0 (slope m0) to p1 (slope m1)."""
    s2, s3 = s * s, s * s * s
    return (
        (2 * s3 - 3 * s2 + 1) * p0
        + (s3 - 2 * s2 + s) * m0
        + (-2 * s3 + 3 * s2) * p1
        + (s3 - s2) * m1
    )


def _leg_ik(z, y):
    """Sagittal 2-link IK: ankle target (z forward, y up) from the hip, in leg lengths -> (hip
    flexion, knee flexion) rad, for the default thigh/shin proportions."""
    a, b = -OFFSETS[11, 1] / LEG, -OFFSETS[12, 1] / LEG
    d = np.clip(np.sqrt(z * z + y * y), 0.3, 0.999)
    inner = np.arccos(np.clip((a * a + b * b - d * d) / (2 * a * b), -1, 1))
    beta = np.arccos(np.clip((a * a + d * d - b * b) / (2 * a * d), -1, 1))
    return np.arctan2(z, -y) + beta, np.pi - inner


def _gait_leg(u, duty, stride, e_edge, e_mid, clear):
    """One leg over a gait cycle u in [0, 1): stance (u < duty) sweeps the ankle back linearly
    from +stride to -stride (leg lengths) so the planted foot moves at constant speed; swing is a
    C1 Hermite back to +stride with the speed matched at both ends, lifted by clear * sin(pi s^0.8).
    Returns (hip flexion, knee flexion, swing lift in leg lengths), each like u."""
    s = np.clip((u - duty) / (1.0 - duty), 0.0, 1.0)
    slope = -2.0 * stride * (1.0 - duty) / duty
    lift = np.where(u < duty, 0.0, clear * np.sin(np.pi * s**0.8))
    ext = e_edge + (e_mid - e_edge) * np.sin(np.pi * np.clip(u / duty, 0.0, 1.0)) ** 2
    z_st = stride * (1.0 - 2.0 * u / duty)
    y_st = -np.sqrt(np.maximum(ext * ext - z_st * z_st, 0.09))
    z_sw = _hermite(s, -stride, stride, slope, slope)
    y_sw = -np.sqrt(e_edge * e_edge - stride * stride) + lift
    hip, knee = _leg_ik(np.where(u < duty, z_st, z_sw), np.where(u < duty, y_st, y_sw))
    return hip, knee, lift


def _zeros(m: int, t: np.ndarray) -> Angles:
    """All angle channels at 0, each [m, T]."""
    return {k: np.zeros((m, t.shape[1])) for k in DOFS}


def _mirror(ang: Angles, flip: np.ndarray) -> Angles:
    """Swap left/right channels (and negate twist/side lean) on clips where flip [m, 1] is True."""
    out = dict(ang)
    for k in DOFS:
        if k.startswith("l_"):
            r = "r_" + k[2:]
            out[k] = np.where(flip, ang[r], ang[k])
            out[r] = np.where(flip, ang[k], ang[r])
    for k in ("spine_twist", "spine_side"):
        out[k] = np.where(flip, -ang[k], ang[k])
    return out


def _legs_gait(ang, u_l, duty, stride, e_edge, e_mid, clear, dorsi) -> np.ndarray:
    """Fill both legs with the gait (toes raised in swing; the right leg half a cycle later);
    returns the lower of the two swing lifts [m, T] in metres (> 0 only in flight)."""
    lifts = []
    for side, u in (("l", u_l), ("r", np.mod(u_l + 0.5, 1.0))):
        hip, knee, lift = _gait_leg(u, duty, stride, e_edge, e_mid, clear)
        ang[side + "_hip_flex"], ang[side + "_knee"] = hip, knee
        ang[side + "_ankle"] = (
            -dorsi * np.sin(np.pi * np.clip((u - duty) / (1 - duty), 0, 1)) ** 2
        )
        ang[side + "_hip_abd"] = ang[side + "_hip_abd"] + 0.03
        lifts.append(lift)
    return np.minimum(lifts[0], lifts[1]) * LEG


def _arms_swing(ang, u_l, swing, elbow) -> None:
    """Arms swing opposite to the legs (left arm forward when the right leg is forward)."""
    ang["l_sh_flex"] = swing * np.cos(2 * np.pi * (u_l + 0.5))
    ang["r_sh_flex"] = swing * np.cos(2 * np.pi * u_l)
    for side in ("l", "r"):
        ang[side + "_sh_abd"] = ang[side + "_sh_abd"] + 0.12
        ang[side + "_elbow"] = elbow + 0.3 * elbow * ang[side + "_sh_flex"]


# ---------------------------------------------------------------- actions
# Each returns (angles {dof: [m, T]}, heading rate omega [m, T] rad/s, flight lift [m, T] m,
# extra forward speed during flight [m, T] m/s).


def _walk(rng, m, t):
    """Walking forward: cadence 1.7-2.2 steps/s, duty 0.55-0.62, mild random heading curvature."""
    ang = _zeros(m, t)
    f, duty = _u(rng, 0.85, 1.1, m), _u(rng, 0.55, 0.62, m)
    u_l = np.mod(f * t + _u(rng, 0, 1, m), 1.0)
    ext = _u(rng, 0.985, 0.998, m), _u(rng, 0.94, 0.97, m)
    stride, clear = _u(rng, 0.32, 0.46, m), _u(rng, 0.12, 0.2, m)
    _legs_gait(ang, u_l, duty, stride, ext[0], ext[1], clear, _u(rng, 0.2, 0.4, m))
    _arms_swing(ang, u_l, _u(rng, 0.15, 0.45, m), _u(rng, 0.15, 0.45, m))
    ang["spine_lean"] = _u(rng, 0.0, 0.1, m) + 0 * t
    ang["spine_twist"] = _u(rng, 0.03, 0.1, m) * np.cos(2 * np.pi * u_l)
    omega = _u(rng, -0.3, 0.3, m) + _u(rng, 0, 0.2, m) * np.sin(
        2 * np.pi * _u(rng, 0.1, 0.4, m) * t + _u(rng, 0, 2 * np.pi, m)
    )
    return ang, omega, 0 * omega, 0 * omega


def _run(rng, m, t):
    """Running: cadence 2.6-3.2 steps/s, duty 0.3-0.38, bent knees and arms, short flights."""
    ang = _zeros(m, t)
    f, duty = _u(rng, 1.3, 1.6, m), _u(rng, 0.3, 0.38, m)
    u_l = np.mod(f * t + _u(rng, 0, 1, m), 1.0)
    ext = _u(rng, 0.97, 0.99, m), _u(rng, 0.9, 0.93, m)
    stride, clear = _u(rng, 0.36, 0.48, m), _u(rng, 0.3, 0.45, m)
    feet = _legs_gait(
        ang, u_l, duty, stride, ext[0], ext[1], clear, _u(rng, 0.1, 0.3, m)
    )
    _arms_swing(ang, u_l, _u(rng, 0.4, 0.7, m), _u(rng, 1.2, 1.6, m))
    ang["spine_lean"] = _u(rng, 0.12, 0.25, m) + 0 * t
    ang["spine_twist"] = _u(rng, 0.05, 0.15, m) * np.cos(2 * np.pi * u_l)
    omega = _u(rng, -0.15, 0.15, m) + 0 * t
    # Flight between the two stances of a cycle: a ballistic arc of duration tf, height g tf^2 / 8,
    # on top of the swing feet's own lift (so the pelvis does not drop while both feet rise).
    v = np.mod(2 * u_l, 1.0)
    s = np.clip((v - 2 * duty) / (1 - 2 * duty), 0.0, 1.0)
    tf = (1 - 2 * duty) / (2 * f)
    lift = GRAVITY * tf**2 / 8 * 4 * s * (1 - s) + feet
    return ang, omega, lift, 0 * omega


def _jump(rng, m, t):
    """One or two vertical jumps in place or slightly forward: crouch, ballistic flight, landing."""
    ang = _zeros(m, t)
    crouch, flight, arms = 0 * t, 0 * t, 0 * t
    lift = np.zeros((m, t.shape[1]))
    depth, dur = _u(rng, 0.8, 1.3, m), _u(rng, 0.55, 0.8, m)
    tf, period = _u(rng, 0.3, 0.45, m), _u(rng, 1.1, 1.5, m)
    t0 = _u(rng, 0.55, 0.9, m)
    jumps = rng.randint(1, 3, size=(m, 1))
    for k in range(2):
        on = jumps > k
        up = (
            t0 + k * period
        )  # take-off at 90% of the crouch bump, landing at 10% of the next
        land = up + tf
        crouch = crouch + on * (
            _bump(t, up - 0.9 * dur, dur) + _bump(t, land - 0.1 * dur, dur)
        )
        s = np.clip((t - up) / tf, 0.0, 1.0)
        lift = lift + on * GRAVITY * tf**2 / 2 * s * (1 - s)
        flight = flight + on * ((t >= up) & (t <= land))
        arms = arms + on * _bump(t, up - 0.3 * dur, tf + 0.6 * dur)
    knee = depth * crouch
    for side in ("l", "r"):
        ang[side + "_knee"] = knee
        ang[side + "_hip_flex"] = 0.65 * knee
        ang[side + "_hip_abd"] = 0.05 + 0 * t
        ang[side + "_sh_flex"] = _u(rng, 1.2, 2.2, m) * arms - 0.4 * knee
        ang[side + "_sh_abd"] = 0.15 + 0 * t
        ang[side + "_elbow"] = 0.2 + 0.3 * arms
    ang["spine_lean"] = 0.35 * knee
    ang["head_nod"] = -0.15 * knee
    drift = _u(rng, 0.0, 0.8, m) * flight
    return ang, 0 * lift, lift, drift


def _wave(rng, m, t):
    """Standing and waving one raised arm (random side): the forearm swings in the frontal plane."""
    ang = _zeros(m, t)
    up = _ramp(t, _u(rng, 0.0, 0.6, m), _u(rng, 0.3, 0.6, m))
    lower = rng.uniform(size=(m, 1)) < 0.5
    up = up * (1 - lower * _ramp(t, _u(rng, 2.2, 2.6, m), _u(rng, 0.3, 0.4, m)))
    wave = _u(rng, 0.25, 0.5, m) * np.sin(
        2 * np.pi * _u(rng, 1.2, 2.5, m) * t + _u(rng, 0, 2 * np.pi, m)
    )
    ang["l_sh_abd"] = 0.12 + up * _u(rng, 1.2, 1.8, m)
    ang["l_sh_flex"] = up * _u(rng, 0.1, 0.5, m)
    ang["l_elbow_z"] = up * (_u(rng, 0.7, 1.2, m) + wave)
    ang["l_elbow"] = 0.15 + 0.2 * up
    ang["r_sh_abd"] = _u(rng, 0.08, 0.2, m) + 0 * t
    ang["r_elbow"] = _u(rng, 0.1, 0.4, m) + 0 * t
    ang["spine_side"] = -0.05 * up
    ang["head_nod"] = _u(rng, -0.1, 0.1, m) + 0 * t
    for side in ("l", "r"):
        ang[side + "_knee"] = _u(rng, 0.0, 0.1, m) + 0 * t
        ang[side + "_hip_flex"] = ang[side + "_knee"] / 2
        ang[side + "_hip_abd"] = 0.05 + 0 * t
    z = 0 * up
    return _mirror(ang, rng.uniform(size=(m, 1)) < 0.5), z, z, z


def _turn(rng, m, t):
    """Stepping in place while the heading rotates at a random rate and sign."""
    ang = _zeros(m, t)
    f, duty = _u(rng, 0.8, 1.1, m), _u(rng, 0.55, 0.65, m)
    u_l = np.mod(f * t + _u(rng, 0, 1, m), 1.0)
    ext = _u(rng, 0.975, 0.995, m)
    _legs_gait(
        ang, u_l, duty, 0.0, ext, ext, _u(rng, 0.08, 0.16, m), _u(rng, 0.1, 0.3, m)
    )
    _arms_swing(ang, u_l, _u(rng, 0.05, 0.2, m), _u(rng, 0.1, 0.4, m))
    sign = np.where(rng.uniform(size=(m, 1)) < 0.5, -1.0, 1.0)
    # 0 in double support, mean 1
    pivot = 1 - np.cos(4 * np.pi * (u_l - (duty - 0.5) / 2))
    omega = sign * _u(rng, 0.6, 1.6, m) * _ramp(t, _u(rng, 0.0, 0.4, m), 0.4) * pivot
    return ang, omega, 0 * omega, 0 * omega


def _kick(rng, m, t):
    """Standing; one leg (random side) kicks forward once or twice, arms out for balance."""
    ang = _zeros(m, t)
    dur, height = _u(rng, 0.6, 0.95, m), _u(rng, 1.0, 1.6, m)
    start = _u(rng, 0.2, 0.8, m)
    kicks = rng.randint(1, 3, size=(m, 1))
    pulse, chamber = 0 * t, 0 * t
    for k in range(2):
        t0 = start + k * (dur + _u(rng, 0.1, 0.4, m))
        s = np.clip((t - t0) / dur, 0.0, 1.0)
        pulse = pulse + (kicks > k) * np.sin(np.pi * s) ** 2
        chamber = (
            chamber + (kicks > k) * np.sin(2 * np.pi * s) ** 2
        )  # bent knee before/after
    ang["l_hip_flex"] = height * pulse
    ang["l_knee"] = (
        height * _u(rng, 0.45, 0.55, m) * chamber
    )  # knee ~ 2 hip: foot lifts straight up
    ang["l_ankle"] = 0.5 * pulse**3  # point the toe only once the foot is up
    ang["l_hip_abd"] = 0.04 + 0 * t
    ang["r_hip_abd"] = 0.04 + 0 * t
    ang["l_sh_abd"] = 0.15 + _u(rng, 0.3, 0.7, m) * pulse
    ang["r_sh_abd"] = 0.15 + _u(rng, 0.3, 0.7, m) * pulse
    ang["r_sh_flex"] = _u(rng, 0.2, 0.6, m) * pulse
    ang["l_sh_flex"] = -0.2 * pulse
    ang["l_elbow"] = 0.3 + 0 * t
    ang["r_elbow"] = 0.3 + 0.3 * pulse
    ang["spine_lean"] = -_u(rng, 0.1, 0.25, m) * pulse
    z = 0 * pulse
    return _mirror(ang, rng.uniform(size=(m, 1)) < 0.5), z, z, z


_MAKERS = (_walk, _run, _jump, _wave, _turn, _kick)


# ---------------------------------------------------------------- kinematics


def _rot(axis: int, a: np.ndarray) -> np.ndarray:
    """Rotation matrices float32 [..., 3, 3] by angles a [...] about axis 0 (x), 1 (y) or 2 (z)."""
    c, s = np.cos(a), np.sin(a)
    r = np.zeros(a.shape + (3, 3), dtype=np.float32)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i], r[..., i, j], r[..., j, i], r[..., j, j] = c, -s, s, c
    return r


def _local_rotations(a: Angles) -> Dict[int, np.ndarray]:
    """Joint index -> local rotation [n, T, 3, 3] that moves that joint's children."""
    x = lambda v: _rot(0, v)  # noqa: E731
    return {
        1: _rot(1, a["spine_twist"]) @ _rot(2, a["spine_side"]) @ x(a["spine_lean"]),
        2: x(a["head_nod"]),
        4: _rot(2, a["l_sh_abd"]) @ x(-a["l_sh_flex"]),
        5: _rot(2, a["l_elbow_z"]) @ x(-a["l_elbow"]),
        7: _rot(2, -a["r_sh_abd"]) @ x(-a["r_sh_flex"]),
        8: _rot(2, -a["r_elbow_z"]) @ x(-a["r_elbow"]),
        10: _rot(2, a["l_hip_abd"]) @ x(-a["l_hip_flex"]),
        11: x(a["l_knee"]),
        12: x(a["l_ankle"]),
        14: _rot(2, -a["r_hip_abd"]) @ x(-a["r_hip_flex"]),
        15: x(a["r_knee"]),
        16: x(a["r_ankle"]),
    }


def _forward_kinematics(a: Angles, offsets: np.ndarray) -> np.ndarray:
    """Angles {dof: [n, T]} and offsets [n, J, 3] -> body-frame positions [n, T, J, 3], pelvis at 0."""
    local = _local_rotations(a)
    n, t = a["spine_lean"].shape
    pos = [np.zeros((n, t, 3), dtype=np.float32)]
    glob = {}
    for j in range(1, J):
        p, off = PARENTS[j], offsets[:, None, j, :, None].astype(
            np.float32
        )  # [n, 1, 3, 1]
        if p == 0:  # the pelvis does not rotate in the body frame
            pos.append(np.broadcast_to(off[..., 0], (n, t, 3)))
            glob[j] = local.pop(j, None)
            continue
        pos.append(pos[p] + (glob[p] @ off)[..., 0])
        if j in local:
            glob[j] = glob[p] @ local.pop(j)
    return np.stack(pos, axis=2).astype(np.float64)


def _place(body, omega, lift, drift) -> np.ndarray:
    """Body-frame clips [n, T, J, 3] -> world [n, T, J, 3]: grounded, turned by the integrated
    heading, and translated so the lowest foot joint stays fixed in xz while it is on the ground.
    """
    n, t = omega.shape
    height = -body[:, :, FEET, 1].min(axis=2) + lift  # lowest foot joint at y = lift
    theta = np.concatenate(
        [np.zeros((n, 1)), np.cumsum(omega[:, :-1], axis=1) / FPS], axis=1
    )
    turned = _yaw(theta[:, :, None], body)
    feet = turned[:, :, FEET]
    low = np.argmin(feet[:, :, :, 1], axis=2)[:, :, None, None]  # [n, T, 1, 1]
    here = np.take_along_axis(feet[:, :-1], low[:, :-1], axis=2)[:, :, 0]
    there = np.take_along_axis(feet[:, 1:], low[:, :-1], axis=2)[:, :, 0]
    step = here - there  # root motion that keeps the anchored foot joint still
    ground = lift[:, :-1] < 1e-3
    last = np.maximum.accumulate(np.where(ground, np.arange(t - 1), 0), axis=1)
    step = np.take_along_axis(
        step, last[:, :, None], axis=1
    )  # airborne: keep last velocity
    forward = _yaw(theta[:, :-1], np.array([0.0, 0.0, 1.0]) + np.zeros((n, t - 1, 3)))
    step = step + (~ground * drift[:, :-1] / FPS)[:, :, None] * forward
    root = np.concatenate([np.zeros((n, 1, 3)), np.cumsum(step, axis=1)], axis=1)
    root[:, :, 1] = height
    return turned + root[:, :, None, :]


# ---------------------------------------------------------------- public API


def _noise(rng, n: int, t: np.ndarray) -> np.ndarray:
    """Low-frequency angle noise [n, T, D]: per channel a sum of 2 random sinusoids (0.15-1 Hz).
    The right leg gets the left leg's noise (abduction mirrored) so both planted feet move alike.
    """
    d = len(DOFS)
    amp = rng.uniform(0.0, 0.03, size=(n, 1, d, 2))
    freq = rng.uniform(0.15, 1.0, size=(n, 1, d, 2))
    phase = rng.uniform(0.0, 2 * np.pi, size=(n, 1, d, 2))
    noise = (amp * np.sin(2 * np.pi * freq * t[:, :, None, None] + phase)).sum(axis=3)
    for k in ("hip_flex", "knee", "ankle"):
        noise[:, :, DOFS.index("r_" + k)] = noise[:, :, DOFS.index("l_" + k)]
    noise[:, :, DOFS.index("r_hip_abd")] = -noise[:, :, DOFS.index("l_hip_abd")]
    return noise


def generate(n: int, seed: int, frames: int = FRAMES) -> Tuple[np.ndarray, np.ndarray]:
    """(joints float32 [n, frames, J, 3] in metres, y up; labels int64 [n]) deterministic from seed."""
    if int(n) != n or n < 1:
        raise ValueError("n must be an integer >= 1, got n=%r" % (n,))
    if int(frames) != frames or frames < 2:
        raise ValueError("frames must be an integer >= 2, got frames=%r" % (frames,))
    n, frames = int(n), int(frames)
    rng = np.random.RandomState(seed)
    labels = rng.permutation(np.arange(n) % len(ACTIONS)).astype(np.int64)
    t = np.arange(frames)[None, :] / FPS
    ang = {k: np.zeros((n, frames)) for k in DOFS}
    omega, lift, drift = (np.zeros((n, frames)) for _ in range(3))
    for a, make in enumerate(_MAKERS):
        idx = np.nonzero(labels == a)[0]
        if len(idx) == 0:
            continue
        part, omega[idx], lift[idx], drift[idx] = make(rng, len(idx), t)
        for k in DOFS:
            ang[k][idx] = part[k]
    noise = _noise(rng, n, t)
    for i, k in enumerate(DOFS):
        ang[k] = ang[k] + noise[:, :, i]
    for side in ("l", "r"):  # keep the sole level: ankle cancels the shin's pitch
        ang[side + "_ankle"] = (
            ang[side + "_ankle"] + ang[side + "_hip_flex"] - ang[side + "_knee"]
        )
    scale = rng.uniform(1 - BODY_SCALE, 1 + BODY_SCALE, size=(n, 1, 1))
    body = _forward_kinematics(ang, OFFSETS[None] * scale)
    return _place(body, omega, lift, drift).astype(np.float32), labels


def clip_lengths(n: int, seed: int) -> np.ndarray:
    """Clip lengths int64 [n], uniform in [MIN_FRAMES, FRAMES], deterministic from seed."""
    return np.random.RandomState([seed, 7]).randint(MIN_FRAMES, FRAMES + 1, n)


def dataset(split: str) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """('train' | 'val' | 'test') -> (features float32 [n, FRAMES, F] zero-padded, labels int64 [n],
    lengths int64 [n]); clips generate(n, seed) of SPLITS, cut to clip_lengths(n, seed).
    """
    if split not in SPLITS:
        raise ValueError(
            "split must be one of %s, got split=%r" % (sorted(SPLITS), split)
        )
    n, seed = SPLITS[split]
    joints, labels = generate(n, seed)
    lengths = clip_lengths(n, seed)
    return encode_padded(joints, lengths, SKELETON), labels, lengths
