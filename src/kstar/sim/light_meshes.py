"""Lighter visual meshes for software rendering: same physics, a fraction of the triangles.

robosuite's Panda and mount visual meshes hold about 336k triangles in our scene; with MuJoCo's
software OpenGL on a CPU, drawing them is nearly all the cost of a camera frame (35 ms at 128 px,
4 ms with the visual meshes hidden). At 128 px most of those triangles are smaller than a pixel, so we
simplify every *visual-only* mesh (one that only ``contype=0 conaffinity=0`` geoms use) with more than
``min_faces`` triangles to ``ratio`` of them (quadric edge collapse, ``fast-simplification``). Collision
meshes, masses and inertias are untouched (a test compares them), so a trajectory is the same with
either; only the pictures differ, by a few pixels along silhouettes.

Simplified meshes are written once as binary STL files into a cache directory (``KSTAR_CACHE`` or
``~/.cache/kstar``), keyed by the source file's contents and the ratio, and written atomically.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

DEFAULT_RATIO = 0.1  # keep 10% of the triangles
MIN_FACES = 500


def cache_dir() -> Path:
    root = Path(os.environ.get("KSTAR_CACHE", Path.home() / ".cache" / "kstar"))
    out = root / "meshes"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError:  # no writable home (some CI runners): a per-user temporary directory
        out = Path(tempfile.gettempdir()) / f"kstar-meshes-{os.getuid()}"
        out.mkdir(parents=True, exist_ok=True)
    return out


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``[V, 3]`` and triangles ``[F, 3]`` of an OBJ (polygons fanned) or STL (binary or ASCII) file."""
    if path.suffix.lower() == ".obj":
        verts, faces = [], []
        for line in path.read_text(errors="replace").splitlines():
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
        return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    data = path.read_bytes()
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if len(data) == 84 + 50 * n:  # binary STL
        rec = np.frombuffer(data, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), offset=84)
        tri = rec["v"].astype(np.float64).reshape(-1, 3)
    else:  # ASCII STL
        tri = np.array(
            [[float(x) for x in line.split()[1:4]] for line in data.decode(errors="replace").splitlines()
             if line.strip().startswith("vertex")]
        )  # fmt: skip
    verts, inverse = np.unique(tri, axis=0, return_inverse=True)
    return verts, inverse.reshape(-1, 3).astype(np.int64)


def write_stl(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    tri = verts[faces].astype(np.float32)  # [F, 3, 3]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    rec = np.zeros(len(faces), dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rec["n"], rec["v"] = normals, tri
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_bytes(b"kstar simplified mesh".ljust(80, b" ") + len(faces).to_bytes(4, "little") + rec.tobytes())
    os.replace(tmp, path)


def simplified(path: Path, ratio: float = DEFAULT_RATIO, min_faces: int = MIN_FACES) -> Path:
    """The cached simplified copy of mesh ``path`` (``path`` itself when it is already small)."""
    digest = hashlib.sha1(path.read_bytes() + f"{ratio:.4f}".encode()).hexdigest()[:16]
    out = cache_dir() / f"{path.stem}_{digest}.stl"
    if out.exists():
        return out
    verts, faces = read_mesh(path)
    if len(faces) <= min_faces:
        return path
    import fast_simplification  # mesh simplification, once per mesh (optional speed-up)

    # weld coincident vertices (exported shells repeat them per face; the simplifier needs a connected mesh)
    verts, inverse = np.unique(np.round(verts, 6), axis=0, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]

    v2, f2 = fast_simplification.simplify(verts.astype(np.float32), faces.astype(np.int32), 1.0 - ratio)
    write_stl(out, np.asarray(v2, dtype=np.float64), np.asarray(f2, dtype=np.int64))
    return out


def lighten_visual_meshes(mjcf_root, ratio: float = DEFAULT_RATIO, min_faces: int = MIN_FACES) -> int:
    """Point the visual-only ``<mesh>`` assets of an MJCF element tree at simplified copies; returns how many."""
    collision_meshes, visual_meshes = set(), set()
    for geom in mjcf_root.iter("geom"):
        mesh = geom.get("mesh")
        if mesh is None:
            continue
        visual = geom.get("contype") == "0" and geom.get("conaffinity") == "0"
        (visual_meshes if visual else collision_meshes).add(mesh)
    changed = 0
    for mesh in mjcf_root.iter("mesh"):
        name, file = mesh.get("name"), mesh.get("file")
        if file is None or name not in visual_meshes or name in collision_meshes:
            continue
        src = Path(file)
        if not src.is_file():
            continue
        dst = simplified(src, ratio, min_faces)
        if dst != src:
            mesh.set("file", str(dst))
            changed += 1
    return changed
