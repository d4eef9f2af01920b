"""Runs hangnet trials in Blender's cloth simulation, in Blender's own Python.

This file is a script for a Python that has `bpy` (Blender as a module). It
imports only bpy, mathutils, numpy, the standard library and its sibling
blender_meshes.py (found beside it: Python puts a script's folder on its
path), because bpy 5.0.1 needs numpy < 2 and cannot share an environment with
hangnet (zarr 3 needs numpy >= 2). `hangnet.sim.blender` writes a job file, runs

    BLENDER_PYTHON blender_worker.py JOB.json OUT_DIR

and reads one `trial-<index>.npz` per finished trial. Each file is written
atomically, so if Blender crashes, the trials already finished are kept and the
engine knows which trial was running.

The trial follows hangnet's protocol (section 2 of the paper):
1. hang: the garment hangs as a flat sheet from its pin vertex, high enough to
   clear the hanger, until it is static;
2. lower: the pin comes down to its sampled location at the protocol's speed;
3. hold: the pin stays there until the garment is static (or the cap);
4. release: the pin lets go and the garment is tracked for n_frames frames.
With `protocol.start: flat` (the paper's published script) the sheet starts
flat at its pin instead, with no hang or lowering, and with `release: timed`
the hold lasts `hold_s` whether the garment is static or not.

The pin is the object itself: its pin vertex is fully pinned, so it follows
the object's location. Location and pin weight are driven by custom properties
of the scene, which the trial changes between frames. Drivers do not reset
Blender's cloth cache; inserting keyframes mid-bake does, and so does
assigning the object's location directly (the cloth freezes).
"""

from __future__ import annotations

import json
import math
import os
import sys
import traceback
from pathlib import Path

import numpy as np
from blender_meshes import primitive_mesh

STATUS_OK, STATUS_FAILED = 1, 2
EXIT_API = 3  # this Blender's API lacks something the trial needs


class ApiError(RuntimeError):
    """A Blender feature the worker needs is missing or behaves differently."""


def feature(name: str):
    """Decorator: turn an AttributeError/TypeError in `fn` into an ApiError naming `name`."""

    def wrap(fn):
        def inner(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except (AttributeError, TypeError) as exc:
                raise ApiError(f"{name}: {exc}") from exc

        return inner

    return wrap


# --- the scene --------------------------------------------------------------


@feature("collision modifier (object.collision)")
def add_obstacle(bpy, name, verts, faces, job):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.modifiers.new("collision", "COLLISION")
    settings = obj.collision
    settings.thickness_outer = job["blender"]["obstacle_thickness_m"]
    settings.cloth_friction = job["blender"]["obstacle_friction"]
    settings.use_culling = False  # collide from both sides, as hangnet's solids do
    return obj


@feature("scene setup (render.fps, gravity)")
def setup_scene(bpy, job):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = round(1.0 / job["protocol"]["frame_dt_s"])
    scene.render.fps_base = scene.render.fps * job["protocol"]["frame_dt_s"]
    scene.use_gravity = True
    scene.gravity = job["gravity"]
    obstacles = []
    for k, prim in enumerate(job["primitives"]):
        verts, faces = primitive_mesh(prim)
        obstacles.append((verts, faces))
        add_obstacle(bpy, f"obstacle{k}", verts, faces, job)
    return scene, obstacles


# --- the garment ------------------------------------------------------------


def add_driver(obj_or_settings, path, scene, prop, index=-1):
    fcurve = (
        obj_or_settings.driver_add(path, index) if index >= 0 else obj_or_settings.driver_add(path)
    )
    driver = fcurve.driver
    driver.type = "SCRIPTED"
    var = driver.variables.new()
    var.name = "value"
    var.type = "SINGLE_PROP"
    var.targets[0].id_type = "SCENE"
    var.targets[0].id = scene
    var.targets[0].data_path = f'["{prop}"]'
    driver.expression = "value"
    driver.use_self = False


@feature("cloth modifier settings")
def configure_cloth(cloth, job):
    b, fps = job["blender"], round(1.0 / job["protocol"]["frame_dt_s"])
    s = cloth.settings
    s.quality = b["quality"]
    s.mass = b["vertex_mass_kg"]
    s.tension_stiffness = b["tension_stiffness"]
    s.compression_stiffness = b["compression_stiffness"]
    s.shear_stiffness = b["shear_stiffness"]
    s.bending_stiffness = b["bending_stiffness"]
    s.tension_damping = b["tension_damping"]
    s.compression_damping = b["tension_damping"]  # one value, as in Blender's cotton preset
    s.shear_damping = b["shear_damping"]
    s.bending_damping = b["bending_damping"]
    s.time_scale = b["time_scale"] if b["time_scale"] else math.sqrt(1000.0) / fps
    s.vertex_group_mass = "pin"
    s.pin_stiffness = 1.0
    c = cloth.collision_settings
    c.use_collision = True
    c.use_self_collision = False  # switched on at release (Run.release)
    c.self_distance_min = job["material"]["thickness_m"]
    c.distance_min = b["collision_distance_m"] or job["material"]["thickness_m"]
    c.collision_quality = b["collision_quality"]
    # Last, so they win; the config refuses the names the trial itself drives.
    for name, value in b["cloth_settings"].items():
        if not hasattr(s, name):
            raise AttributeError(f"ClothSettings has no setting {name!r}")
        setattr(s, name, value)


@feature("garment object (mesh, vertex group, VertexWeightMix, cloth, drivers)")
def add_garment(bpy, scene, verts, faces, pin_vertex, job, n_cache_frames):
    mesh = bpy.data.meshes.new("garment")
    mesh.from_pydata([tuple(map(float, p)) for p in verts], [], [tuple(f) for f in faces])
    mesh.update()
    obj = bpy.data.objects.new("garment", mesh)
    scene.collection.objects.link(obj)
    group = obj.vertex_groups.new(name="pin")
    if pin_vertex is not None:
        group.add([int(pin_vertex)], 1.0, "REPLACE")
    # The pin weight is A * (1 - release) + 0 * release: 1 while held, 0 once released.
    mix = obj.modifiers.new("release", "VERTEX_WEIGHT_MIX")
    mix.vertex_group_a = "pin"
    mix.default_weight_b = 0.0
    mix.mix_mode = "SET"
    mix.mix_set = "A"
    cloth = obj.modifiers.new("cloth", "CLOTH")
    configure_cloth(cloth, job)
    cloth.point_cache.frame_start = 1
    cloth.point_cache.frame_end = n_cache_frames
    scene.frame_start, scene.frame_end = 1, n_cache_frames
    cloth.settings.air_damping = job["blender"]["held_air_damping"]
    scene["lift"], scene["release"] = 0.0, 0.0
    add_driver(obj, "location", scene, "lift", index=2)
    add_driver(mix, "mask_constant", scene, "release")
    return obj


def world_positions(bpy, obj, buf):
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    evaluated.data.vertices.foreach_get("co", buf)
    m = np.array(evaluated.matrix_world)
    local = buf.reshape(-1, 3)
    return local @ m[:3, :3].T + m[:3, 3]


# --- depth -------------------------------------------------------------------


@feature("mathutils.bvhtree ray casting")
def depth_mm(garment_xyz, triangles, obstacles, cam):
    """Depth along the optical axis (mm, uint16; 0 = no return) by ray casting a BVH."""
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree

    verts = [tuple(map(float, p)) for p in garment_xyz]
    polys = [tuple(map(int, t)) for t in triangles]
    for ov, of in obstacles:
        base = len(verts)
        verts += [tuple(map(float, p)) for p in ov]
        polys += [tuple(base + i for i in f) for f in of]
    tree = BVHTree.FromPolygons(verts, polys, all_triangles=False, epsilon=0.0)
    pose = np.asarray(cam["world_from_camera"])
    rot, eye = pose[:3, :3], Vector(pose[:3, 3])
    h, w = cam["height"], cam["width"]
    v, u = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    rays = np.stack([(u - cam["cx"]) / cam["fx"], (v - cam["cy"]) / cam["fy"], np.ones_like(u)], -1)
    # A ray with unit depth along the optical axis: hit distance / |ray| = depth.
    rays = rays.reshape(-1, 3) @ rot.T
    lengths = np.linalg.norm(rays, axis=1)
    out = np.zeros(h * w, dtype=np.float64)
    limit = cam["max_range_m"] * lengths.max() + 1.0
    for k in range(h * w):
        hit = tree.ray_cast(eye, Vector(rays[k] / lengths[k]), limit)
        if hit[0] is not None:
            out[k] = hit[3] / lengths[k]
    mm = np.where((out > 0) & (out <= cam["max_range_m"]), np.round(out * 1000.0), 0)
    return mm.reshape(h, w).astype(np.uint16)


# --- one trial -----------------------------------------------------------------


class Run:
    """One garment in the scene, advanced frame by frame; world positions out."""

    def __init__(self, bpy, scene, job, local, origin, pin_vertex, lift, n_cache_frames):
        self.bpy, self.scene, self.job = bpy, scene, job
        self.dt = job["protocol"]["frame_dt_s"]
        self.obj = add_garment(bpy, scene, local, job["faces"], pin_vertex, job, n_cache_frames + 2)
        self.obj.location = tuple(origin)
        if pin_vertex is None:  # a free drop: released from the start
            self.release()
        self.buf = np.empty(len(local) * 3, dtype=np.float64)
        self.frame = 1
        scene["lift"] = lift
        scene["release"] = 1.0 if pin_vertex is None else 0.0
        scene.update_tag()
        scene.frame_set(1)
        self.x = world_positions(bpy, self.obj, self.buf)

    def advance(self):
        """One frame; returns the largest vertex speed (m/s). Raises Diverged."""
        self.frame += 1
        self.scene.update_tag()  # without it, drivers miss the new property values
        self.scene.frame_set(self.frame)
        x = world_positions(self.bpy, self.obj, self.buf)
        speed = float(np.linalg.norm(x - self.x, axis=1).max() / self.dt)
        self.x = x
        if not math.isfinite(speed) or speed > self.job["max_speed_m_s"]:
            raise Diverged(f"vertex speed {speed:.3g} m/s at frame {self.frame}")
        return speed

    def release(self):
        self.scene["release"] = 1.0
        # Set directly: a driver on cloth settings is never applied (bpy 5.0.1),
        # and assigning this one setting mid-run keeps the cache going.
        cloth = self.obj.modifiers["cloth"]
        cloth.settings.air_damping = self.job["blender"]["air_damping"]
        cloth.collision_settings.use_self_collision = bool(self.job["blender"]["self_collision"])

    def track(self, n_frames):
        """The positions of this frame and the next n_frames - 1, [n_frames, V, 3]."""
        frames = [self.x]
        for _ in range(n_frames - 1):
            self.advance()
            frames.append(self.x)
        return np.stack(frames)

    def remove(self):
        mesh = self.obj.data
        self.bpy.data.objects.remove(self.obj, do_unlink=True)
        self.bpy.data.meshes.remove(mesh)


def run_drop(bpy, scene, job, trial):
    """A free drop from `start_positions`, no pin, for `n_frames` frames."""
    n = int(trial["n_frames"])
    start = np.asarray(trial["start_positions"], float)
    run = Run(bpy, scene, job, start, (0.0, 0.0, 0.0), None, 0.0, n)
    try:
        return {"status": STATUS_OK, "settle_s": 0.0, "frames": run.track(n)}
    except Diverged as exc:
        return {"status": STATUS_FAILED, "settle_s": math.inf, "reason": str(exc),
                "frames": np.repeat(run.x[None], n, 0)}  # fmt: skip
    finally:
        run.remove()


def run_trial(bpy, scene, obstacles, job, trial):
    """Simulate one trial of the protocol; returns the arrays of its result file."""
    if trial.get("pin_vertex") is None:
        return run_drop(bpy, scene, job, trial)
    p = job["protocol"]
    dt = p["frame_dt_s"]
    timed = p.get("release") == "timed"
    flat = p.get("start") == "flat"
    hold_frames = round(p["hold_s"] / dt) if timed else 0
    cap = hold_frames if timed else int(math.ceil(p["settle_max_s"] / dt))
    start = np.asarray(trial["start_positions"], float)  # world
    n_lower = int(trial["n_lower"])
    lift0 = n_lower * p["lower_speed_m_s"] * dt
    pin_z = float(trial["pin_xyz"][2])
    # The object's origin is below the pin's final place; its z is driven to pin_z + lift.
    origin = np.array([trial["pin_xyz"][0], trial["pin_xyz"][1], 0.0])
    local = start - origin - np.array([0.0, 0.0, pin_z + lift0])
    n_cache = 2 * cap + n_lower + p["n_frames"] + 4
    run = Run(bpy, scene, job, local, origin, trial["pin_vertex"], pin_z + lift0, n_cache)
    result = {"status": STATUS_FAILED, "settle_s": math.inf}
    try:
        # 1. Hang high above the pin location until static (not from flat).
        if not flat and not any(run.advance() < p["settle_speed_m_s"] for _ in range(cap)):
            raise Diverged("not static while hanging in free space within the cap")
        # 2. Lower, then 3. hold until static (or, timed, for hold_s).
        settled_at = None
        for k in range(cap):
            scene["lift"] = pin_z + max(0.0, lift0 - (k + 1) * p["lower_speed_m_s"] * dt)
            static = run.advance() < p["settle_speed_m_s"] and k + 1 >= n_lower
            if static and not timed or timed and k + 1 == hold_frames:
                settled_at = (k + 1) * dt
                break
        if settled_at is None:
            raise Diverged(f"not static within {p['settle_max_s']} s of holding")
        released = run.x.copy()
        # 4. Release and track.
        run.release()
        result.update(
            status=STATUS_OK,
            settle_s=settled_at,
            frames=run.track(p["n_frames"]).astype(np.float32),
            depth_mm=depth_mm(released, job["triangles"], obstacles, job["camera"]),
        )
    except Diverged as exc:
        result["reason"] = str(exc)
        result["frames"] = np.repeat(run.x[None].astype(np.float32), p["n_frames"], 0)
    finally:
        run.remove()
    return result


class Diverged(RuntimeError):
    """The trial diverged or never became static: it is failed, not the run."""


def write_result(out_dir: Path, index: int, result: dict) -> None:
    tmp = out_dir / f"trial-{index}.tmp.npz"
    arrays = {k: np.asarray(v) for k, v in result.items() if k != "reason"}
    arrays["reason"] = np.asarray(result.get("reason", ""))
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    tmp.replace(out_dir / f"trial-{index}.npz")


def main(argv: list[str]) -> int:
    try:
        import bpy
    except ImportError as exc:
        print(json.dumps({"error": f"bpy does not import here: {exc}"}), flush=True)
        return 2
    if argv[1:] == ["--version"]:
        print(json.dumps({"version": bpy.app.version_string}), flush=True)
        return 0
    job = json.loads(Path(argv[1]).read_text())
    out_dir = Path(argv[2])
    crash_at = os.environ.get("HANGNET_BLENDER_CRASH_AT_TRIAL")  # fault injection, for tests
    try:
        scene, obstacles = setup_scene(bpy, job)
        for trial in job["trials"]:
            # The engine blames a crash on the trial announced last.
            print(json.dumps({"running": trial["index"]}), flush=True)
            if crash_at is not None and int(crash_at) == trial["index"]:
                os.abort()
            write_result(out_dir, trial["index"], run_trial(bpy, scene, obstacles, job, trial))
    except ApiError as exc:
        message = f"Blender {bpy.app.version_string}: {exc}"
        print(json.dumps({"error": message, "api": True}), flush=True)
        traceback.print_exc(file=sys.stderr)
        return EXIT_API
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
