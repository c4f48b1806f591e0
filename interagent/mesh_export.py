"""Episodes as meshes for renderers elsewhere (Blender, ...): one binary glTF (GLB) per frame.

Each file holds a scene of 30 nodes, `agent{a}/{body}` for both agents' 15 bodies, each the
body's MuJoCo geoms (capsules, spheres, boxes) as one coloured triangle mesh in the body's own
frame, placed by the node's transform at that frame (metres, z up as in the simulation). The
meshes are built once; per frame only the transforms change. `frames.json` beside them says the
frame rate, the frames' steps and times, and the node names.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np

from interagent.control import Episode
from interagent.sim import constants as C
from interagent.sim.scene import build_world


def geom_mesh(kind: int, size: np.ndarray):
    """The trimesh of one MuJoCo geom in its own frame (capsules along z, as MuJoCo's)."""
    import trimesh

    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[12, 12])
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size[:3])
    raise ValueError(f"no mesh for MuJoCo geom type {mujoco.mjtGeom(kind).name}")


def _pose(pos, quat) -> np.ndarray:
    """4x4 transform of a position and a wxyz quaternion."""
    m = np.eye(4)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, np.float64))
    m[:3, :3], m[:3, 3] = mat.reshape(3, 3), pos
    return m


def body_meshes(world) -> dict[str, object]:
    """{"agent{a}/{body}": trimesh} of every body's geoms, joined, in the body's frame."""
    import trimesh

    m, out = world.model, {}
    for a, agent in enumerate(world.agents):
        rgba = (np.asarray(C.AGENT_RGBA[a]) * 255).astype(np.uint8)
        for b, body in enumerate(agent.body_ids):
            parts = []
            for g in np.flatnonzero(m.geom_bodyid == body):
                mesh = geom_mesh(int(m.geom_type[g]), m.geom_size[g])
                mesh.apply_transform(_pose(m.geom_pos[g], m.geom_quat[g]))
                parts.append(mesh)
            if parts:
                mesh = trimesh.util.concatenate(parts)
                mesh.visual.face_colors = rgba
                out[f"agent{a}/{C.BODY_NAMES[b]}"] = mesh
    return out


def export_episode(ep: Episode | str | Path, out_dir: str | Path, every: int = 1, progress: bool = True) -> dict:
    """Write every `every`-th frame of `ep` as `out_dir/frame_NNNNN.glb`, plus `frames.json`."""
    import trimesh
    from tqdm import tqdm

    ep = Episode.load(ep) if isinstance(ep, (str, Path)) else ep
    if not ep.qpos:
        raise ValueError("the episode holds no states to export")
    if not 1 <= every <= len(ep.qpos):
        raise ValueError(f"every must be 1-{len(ep.qpos)} frames, got {every}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    world = build_world()
    meshes = body_meshes(world)
    steps = list(range(0, len(ep.qpos), every))
    names = list(meshes)
    for n, t in enumerate(tqdm(steps, desc=f"export {out_dir.name}", unit="frame", disable=not progress, leave=False)):
        world.set_qpos(np.asarray(ep.qpos[t], np.float64))
        mujoco.mj_kinematics(world.model, world.data)
        scene = trimesh.Scene()
        for name in names:
            a, body = name.split("/")
            bid = world.agents[int(a[-1])].body_ids[C.BODY_INDEX[body]]
            scene.add_geometry(meshes[name], node_name=name, geom_name=name,
                               transform=_pose(world.data.xpos[bid], world.data.xquat[bid]))  # fmt: skip
        scene.export(out_dir / f"frame_{n:05d}.glb")
    info = {"fps": C.CONTROL_HZ / every, "frames": len(steps), "steps": steps, "times_s": [t / C.CONTROL_HZ for t in steps], "nodes": names,
            "prompts": ep.prompts, "units": "metres, z up"}  # fmt: skip
    (out_dir / "frames.json").write_text(json.dumps(info, indent=1))
    return {"dir": str(out_dir), "frames": len(steps), "nodes": len(names), "fps": info["fps"]}
