"""The ``AssetGenerator`` protocol: what a slot's observations are, and what a generator
makes of them.

An :class:`Observation` is everything the run knows about one object: its fused surface
points (with normals and colours), the floor height, and a few views, each a camera
pose, intrinsics, the keyframe depth, the object's mask in it and (for generators that
read images) an RGB image. A generator turns it into a :class:`GeneratedMesh`: a triangle
mesh in the world frame, at the size the generator believes. The growth stage then puts
the mesh in the library frame (:func:`assetmap.growth.canonical.canonical_frame`), writes
it into the library and fits its pose and scale to the observations by the usual
registration.

Backends (registry stage ``generator``, :mod:`assetmap.backends`): ``observed`` (the
CPU default, :mod:`assetmap.growth.observed`) and ``sam3d`` (SAM 3D Objects,
:mod:`assetmap.growth.sam3d`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import trimesh


@dataclass
class View:
    """One view of the object.

    Attributes:
        T_world_cam: (4, 4) camera-to-world pose (OpenCV axes).
        K: (3, 3) intrinsics of ``depth_m`` (and ``rgb``, ``mask``).
        depth_m: (h, w) float32 depth, metres; 0 = invalid.
        mask: (h, w) bool, the object's pixels (empty for generators that read no images).
        rgb: (h, w, 3) uint8 image, or None when the generator did not ask for images.
        frame: index of the frame the view was taken at.
    """

    T_world_cam: np.ndarray
    K: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    rgb: np.ndarray | None = None
    frame: int = -1

    def __post_init__(self) -> None:
        self.T_world_cam = np.asarray(self.T_world_cam, np.float64)
        self.K = np.asarray(self.K, np.float64)
        self.depth_m = np.asarray(self.depth_m, np.float32)
        self.mask = np.asarray(self.mask, bool)
        if self.T_world_cam.shape != (4, 4) or not np.all(np.isfinite(self.T_world_cam)):
            raise ValueError(f"View of frame {self.frame}: T_world_cam must be a finite (4, 4) matrix")
        if self.K.shape != (3, 3):
            raise ValueError(f"View of frame {self.frame}: K must be (3, 3), got {self.K.shape}")
        if self.depth_m.ndim != 2 or self.mask.shape != self.depth_m.shape:
            raise ValueError(f"View of frame {self.frame}: depth {self.depth_m.shape} and mask "
                             f"{self.mask.shape} must be the same (h, w)")
        if self.rgb is not None and self.rgb.shape[:2] != self.depth_m.shape:
            raise ValueError(f"View of frame {self.frame}: rgb {self.rgb.shape} and depth {self.depth_m.shape} differ")


@dataclass
class Observation:
    """What a run observed of one object (a slot, or slots merged into one object).

    Attributes:
        slot_id: the slot the observation is of (the largest, when merged).
        points_world: (N, 3) float32 fused surface points, world frame, metres.
        normals_world: (N, 3) float32 unit normals toward the observed side (zero rows:
            unknown).
        colors: (N, 3) uint8 fused colours.
        floor_z: world height of the floor the object stands on, metres.
        views: the views that saw it (cameras looking at it, with their depth).
        label: the segmenter's label for it, or None.
        slot_ids: every slot merged into this observation.
        weights: (N,) float32 observation weight of each point (fused observations; ones
            when unknown).
        walls: (W, 4) float64 vertical wall planes ``n . p + d = 0`` (rows ``nx, ny, nz,
            d``, ``n`` a unit vector pointing into the room).
    """

    slot_id: int
    points_world: np.ndarray
    normals_world: np.ndarray
    colors: np.ndarray
    floor_z: float
    views: list[View] = field(default_factory=list)
    label: str | None = None
    slot_ids: tuple[int, ...] = ()
    walls: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    weights: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.points_world = np.asarray(self.points_world, np.float32).reshape(-1, 3)
        n = len(self.points_world)
        self.normals_world = np.asarray(self.normals_world, np.float32).reshape(-1, 3)
        self.colors = np.asarray(self.colors, np.uint8).reshape(-1, 3)
        if len(self.normals_world) != n or len(self.colors) != n:
            raise ValueError(f"Observation of slot {self.slot_id}: {n} points, {len(self.normals_world)} normals, "
                             f"{len(self.colors)} colours")
        if n and not np.all(np.isfinite(self.points_world)):
            raise ValueError(f"Observation of slot {self.slot_id}: non-finite points")
        if not np.isfinite(self.floor_z):
            raise ValueError(f"Observation of slot {self.slot_id}: floor_z must be finite")
        if not self.slot_ids:
            self.slot_ids = (self.slot_id,)
        self.walls = np.asarray(self.walls, np.float64).reshape(-1, 4)
        self.weights = np.ones(n, np.float32) if self.weights is None else \
            np.asarray(self.weights, np.float32).reshape(-1)
        if len(self.weights) != n:
            raise ValueError(f"Observation of slot {self.slot_id}: {n} points, {len(self.weights)} weights")

    @property
    def n_points(self) -> int:
        return int(len(self.points_world))

    def camera_positions(self) -> np.ndarray:
        """(V, 3) world positions of the views' cameras."""
        return np.array([v.T_world_cam[:3, 3] for v in self.views]).reshape(-1, 3)


@dataclass
class GeneratedMesh:
    """A generator's output.

    Attributes:
        mesh_world: the mesh in the world frame, metres (vertex colours where known).
        generator: the generator's name.
        info: what the generator wants recorded with the asset (JSON-able).
        parts_world: convex parts of a collider for it, world frame (empty: settling
            decomposes the mesh itself).
        metric: the mesh is at the observations' own scale (made from the fused points):
            its refit onto the slot it was made from keeps that scale. False (a model's
            guess of the size): the refit fits the scale as for any asset.
    """

    mesh_world: trimesh.Trimesh
    generator: str
    info: dict[str, Any] = field(default_factory=dict)
    parts_world: list[trimesh.Trimesh] = field(default_factory=list)
    metric: bool = False


class GenerationError(ValueError):
    """A generator could not make a mesh of an observation (too little of it, a failed model run)."""


@runtime_checkable
class AssetGenerator(Protocol):
    """Makes a mesh from an observation (see the module docstring)."""

    name: str
    needs_images: bool
    """Whether the views must carry RGB images (else ``View.rgb`` may be None: cheaper)."""

    def generate(self, observation: Observation) -> GeneratedMesh:
        """A mesh of the observed object, in the world frame; raises :class:`GenerationError`."""
        ...
