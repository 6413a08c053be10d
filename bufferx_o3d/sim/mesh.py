"""Triangle meshes for procedural scenes: a builder of transformed primitives and the frozen result."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import open3d as o3d


@dataclass(frozen=True)
class SceneMesh:
    """A triangle soup in world coordinates (metres, z up)."""

    vertices: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (F, 3) uint32

    @property
    def num_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0).astype(np.float64), self.vertices.max(axis=0).astype(np.float64)

    def to_open3d(self) -> o3d.geometry.TriangleMesh:
        mesh = o3d.geometry.TriangleMesh()
        mesh.vertices = o3d.utility.Vector3dVector(self.vertices.astype(np.float64))
        mesh.triangles = o3d.utility.Vector3iVector(self.triangles.astype(np.int32))
        return mesh


def rotation_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_xyz(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return rotation_z(yaw) @ ry @ rx


@lru_cache(maxsize=None)
def _unit(kind: str, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit primitives centred at the origin, extent [-0.5, 0.5] on every axis (z is the axis)."""
    if kind == "box":
        m = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
        m.translate((-0.5, -0.5, -0.5))
    elif kind == "cylinder":
        m = o3d.geometry.TriangleMesh.create_cylinder(0.5, 1.0, resolution, 1)
    elif kind == "cone":
        m = o3d.geometry.TriangleMesh.create_cone(0.5, 1.0, resolution, 1)
        m.translate((0.0, 0.0, -0.5))
    elif kind == "sphere":
        m = o3d.geometry.TriangleMesh.create_sphere(0.5, resolution)
    else:
        raise ValueError(f"unknown primitive {kind!r}")
    return np.asarray(m.vertices, dtype=np.float64).copy(), np.asarray(m.triangles, dtype=np.int64).copy()


@dataclass
class MeshBuilder:
    """Accumulates primitives (scaled, rotated, translated) into one :class:`SceneMesh`."""

    _vertices: list[np.ndarray] = field(default_factory=list)
    _triangles: list[np.ndarray] = field(default_factory=list)  # indices local to their vertex block

    def add(self, vertices: np.ndarray, triangles: np.ndarray) -> None:
        """Add raw world-frame geometry."""
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if t.size and (t.min() < 0 or t.max() >= len(v)):
            raise ValueError("triangle indices out of range")
        self._vertices.append(v)
        self._triangles.append(t)

    def add_primitive(
        self,
        kind: str,
        center: np.ndarray,
        size: np.ndarray,
        rotation: np.ndarray | None = None,
        resolution: int = 12,
    ) -> None:
        """A unit primitive scaled to ``size`` (x, y, z extents), rotated, centred at ``center``."""
        v, t = _unit(kind, resolution)
        v = v * np.asarray(size, dtype=np.float64)
        if rotation is not None:
            v = v @ np.asarray(rotation, dtype=np.float64).T
        self.add(v + np.asarray(center, dtype=np.float64), t)

    def add_box(self, center, size, yaw: float = 0.0, rotation: np.ndarray | None = None) -> None:
        self.add_primitive("box", center, size, rotation if rotation is not None else rotation_z(yaw))

    def add_box_minmax(self, lo, hi) -> None:
        """Axis-aligned box from its two corners."""
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        self.add_primitive("box", (lo + hi) / 2, np.maximum(hi - lo, 1e-4))

    def add_cylinder(self, center, radius: float, height: float, rotation=None, resolution: int = 16) -> None:
        self.add_primitive("cylinder", center, (2 * radius, 2 * radius, height), rotation, resolution)

    def add_cylinder_between(self, a, b, radius: float, resolution: int = 10) -> None:
        """A cylinder whose axis runs from point ``a`` to point ``b``."""
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        axis = b - a
        length = float(np.linalg.norm(axis))
        if length < 1e-6:
            return
        self.add_cylinder((a + b) / 2, radius, length, _rotation_to(axis / length), resolution)

    def add_cone(self, center, radius: float, height: float, rotation=None, resolution: int = 16) -> None:
        self.add_primitive("cone", center, (2 * radius, 2 * radius, height), rotation, resolution)

    def add_sphere(self, center, radius, resolution: int = 8) -> None:
        r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (3,))
        self.add_primitive("sphere", center, 2 * r, None, resolution)

    def add_builder(self, other: "MeshBuilder", rotation: np.ndarray | None = None, offset=None) -> None:
        """Add everything of ``other``, transformed by ``rotation`` then ``offset``."""
        for v, t in zip(other._vertices, other._triangles):
            w = v @ np.asarray(rotation, dtype=np.float64).T if rotation is not None else v
            if offset is not None:
                w = w + np.asarray(offset, dtype=np.float64)
            self._vertices.append(w)
            self._triangles.append(t)

    def build(self) -> SceneMesh:
        if not self._vertices:
            raise ValueError("the scene has no geometry")
        offsets = np.cumsum([0] + [len(v) for v in self._vertices[:-1]])
        v = np.concatenate(self._vertices).astype(np.float32)
        t = np.concatenate([t + o for t, o in zip(self._triangles, offsets)]).astype(np.uint32)
        return SceneMesh(vertices=v, triangles=t)


def _rotation_to(direction: np.ndarray) -> np.ndarray:
    """A rotation taking +z onto the unit vector ``direction``."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, direction)
    c = float(np.dot(z, direction))
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))
