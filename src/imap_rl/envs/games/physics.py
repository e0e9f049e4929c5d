"""MuJoCo scenes of the gym_compete games on the official bindings, with the two fixes the
public victims need (``docs/design.md``, "Two-player games").

1. **Legacy capsule inertia.** MuJoCo ≤ 2.1.1 treated a capsule of radius r and cylinder
   half-length h as a solid cylinder of height H = 2h + r (density 1000). The zoo
   policies' observation statistics hold each body's mass, and they match the old rule
   (a humanoid weighs 39.646 kg, not today's 42.12), so bodies with capsules get their
   mass, centre of mass and principal inertia recomputed by that rule.
2. **cfrc_ext.** ``mj_step`` no longer fills contact forces; ``mj_rnePostConstraint``
   runs after the last substep (and after the forward pass at reset).

Physics settings come from the scene files (RK4, timestep 0.003, PGS, 1000 iterations);
one environment step is ``FRAME_SKIP = 5`` MuJoCo steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

FRAME_SKIP = 5
DENSITY = 1000.0


def _legacy_geom(model: mujoco.MjModel, g: int) -> tuple[float, np.ndarray]:
    """Mass and inertia tensor (in the geom's frame) of geom ``g`` under the MuJoCo ≤ 2.1.1 rule."""
    r, h = model.geom_size[g, 0], model.geom_size[g, 1]
    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
        height = 2 * h + r  # the legacy "cylinder of length L + r"
        m = DENSITY * np.pi * r**2 * height
        side = m * (3 * r**2 + height**2) / 12
        return m, np.diag([side, side, m * r**2 / 2])
    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
        m = DENSITY * 4 / 3 * np.pi * r**3
        return m, np.eye(3) * (0.4 * m * r**2)
    raise ValueError(f"legacy inertia is defined for capsules and spheres, not geom type {model.geom_type[g]}")


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, np.float64))
    return out.reshape(3, 3)


def apply_legacy_capsule_inertia(model: mujoco.MjModel) -> list[int]:
    """Overwrite mass, COM and inertia of every body that has a capsule; returns those bodies."""
    fixed = []
    for b in range(model.nbody):
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == b]
        if not any(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE for g in geoms):
            continue
        parts = []
        for g in geoms:
            m, inertia = _legacy_geom(model, g)
            rot = _quat_to_mat(model.geom_quat[g])
            parts.append((m, model.geom_pos[g].copy(), rot @ inertia @ rot.T))
        mass = sum(p[0] for p in parts)
        com = sum(p[0] * p[1] for p in parts) / mass
        tensor = np.zeros((3, 3))
        for m, pos, inertia in parts:  # parallel-axis theorem about the body's new COM
            d = pos - com
            tensor += inertia + m * (d @ d * np.eye(3) - np.outer(d, d))
        values, vectors = np.linalg.eigh(tensor)
        if np.linalg.det(vectors) < 0:
            vectors[:, 0] *= -1
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, vectors.reshape(-1))
        model.body_mass[b] = mass
        model.body_ipos[b] = com
        model.body_iquat[b] = quat
        model.body_inertia[b] = values
        fixed.append(b)
    data = mujoco.MjData(model)
    mujoco.mj_setConst(model, data)
    return fixed


@dataclass(frozen=True)
class AgentIndex:
    """Where one agent lives in the merged scene (names prefixed ``agentN/``)."""

    bodies: np.ndarray  # its 13 body ids, in file order (torso, lwaist, pelvis, legs, arms)
    qpos: slice
    qvel: slice
    ctrl: slice
    torso: int

    @classmethod
    def find(cls, model: mujoco.MjModel, prefix: str) -> AgentIndex:
        name = lambda kind, i: mujoco.mj_id2name(model, kind, i) or ""  # noqa: E731
        bodies = np.array([b for b in range(model.nbody) if name(mujoco.mjtObj.mjOBJ_BODY, b).startswith(prefix)])
        joints = [j for j in range(model.njnt) if name(mujoco.mjtObj.mjOBJ_JOINT, j).startswith(prefix)]
        acts = [a for a in range(model.nu) if name(mujoco.mjtObj.mjOBJ_ACTUATOR, a).startswith(prefix)]
        q0 = model.jnt_qposadr[joints[0]]
        v0 = model.jnt_dofadr[joints[0]]
        nq = sum({0: 7, 1: 4, 2: 1, 3: 1}[model.jnt_type[j]] for j in joints)
        nv = sum({0: 6, 1: 3, 2: 1, 3: 1}[model.jnt_type[j]] for j in joints)
        return cls(
            bodies,
            slice(q0, q0 + nq),
            slice(v0, v0 + nv),
            slice(acts[0], acts[-1] + 1),
            int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + "torso")),
        )


class Scene:
    """A compiled two-agent scene: legacy-inertia model, data, agent indices, stepping."""

    def __init__(self, xml: str):
        self.model = mujoco.MjModel.from_xml_string(xml)
        apply_legacy_capsule_inertia(self.model)
        self.data = mujoco.MjData(self.model)
        self.agents = [AgentIndex.find(self.model, f"agent{i}/") for i in (0, 1)]

    def step(self, ctrl: np.ndarray) -> None:
        self.data.ctrl[:] = ctrl  # unclipped; MuJoCo clamps to ctrlrange ±0.4
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(self.model, self.data)
        mujoco.mj_rnePostConstraint(self.model, self.data)

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)
        mujoco.mj_rnePostConstraint(self.model, self.data)

    def body_block(self, agent: int) -> np.ndarray:
        """cinert (130) | cvel (78) | qfrc_actuator (23) | clipped cfrc_ext (78) of one agent."""
        a, d = self.agents[agent], self.data
        return np.concatenate(
            [
                d.cinert[a.bodies].ravel(),
                d.cvel[a.bodies].ravel(),
                d.qfrc_actuator[a.qvel],
                np.clip(d.cfrc_ext[a.bodies], -1.0, 1.0).ravel(),
            ]
        )

    def agent_mass(self, agent: int) -> float:
        return float(self.model.body_mass[self.agents[agent].bodies].sum())
