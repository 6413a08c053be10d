"""Ray casting against a scene mesh with Open3D's ``RaycastingScene`` (Embree)."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from .mesh import SceneMesh


class RayCaster:
    """First-hit ray queries and point-to-surface distances for one :class:`SceneMesh`."""

    def __init__(self, mesh: SceneMesh) -> None:
        self.mesh = mesh
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, dtype=np.uint32)),
        )

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances along unit ``directions`` to the first hit (inf on a miss) and the unit normals there."""
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins, dtype=np.float64), d.shape)
        rays = np.concatenate([o, d], axis=1).astype(np.float32)
        ans = self._scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        n = ans["primitive_normals"].numpy().astype(np.float64)
        return t, n

    def unoccluded(self, origins: np.ndarray, targets: np.ndarray, eps: float = 2e-3) -> np.ndarray:
        """True where the straight segment from ``origins`` to ``targets`` (shortened by ``eps``) is free."""
        p = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins, dtype=np.float64), p.shape)
        v = p - o
        length = np.linalg.norm(v, axis=1)
        d = v / np.maximum(length, 1e-12)[:, None]
        t, _ = self.cast(o, d)
        return t >= length - eps

    def inside(self, points: np.ndarray) -> np.ndarray:
        """True where a point lies inside a closed object of the mesh (its boxes, cylinders, cones and
        spheres face outwards).

        Ten rays leave each point (eight level ones, one up, one down); from inside an object most of them
        first hit a face from behind. Several objects overlapping (a bush of spheres) turn a few of those hits
        into front faces, so the point counts as inside when at least six of the ten are back faces.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        a = np.arange(8) * np.pi / 4
        dirs = np.concatenate([np.stack([np.cos(a), np.sin(a), np.zeros(8)], 1), [[0, 0, 1.0], [0, 0, -1.0]]])
        back = np.zeros(len(p), dtype=int)
        for d in dirs:
            t, n = self.cast(p, np.broadcast_to(d, p.shape))
            back += np.isfinite(t) & (n @ d > 0)
        return back >= 6

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance of each point to the nearest surface."""
        q = o3d.core.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        return self._scene.compute_distance(q).numpy().astype(np.float64)
