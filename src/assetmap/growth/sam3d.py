"""The SAM 3D Objects generator (``sam3d``): a mesh from one image crop and mask, as in
the seed paper, placed in the world with the view's depth.

SAM 3D Objects (facebookresearch/sam-3d-objects) is not a PyPI package: install it by
its own setup (``doc/setup.md`` there: a CUDA machine, PyTorch3D, Kaolin), and put its
checkpoint folder (``checkpoints/hf``: ``pipeline.yaml`` and the weight files it names,
gated on Hugging Face) where ``growth.sam3d.weights`` points, or under
``$ASSETMAP_WEIGHTS/sam-3d-objects/``. Nothing is ever downloaded, and the Hugging Face
libraries are switched offline before the model is loaded.

Loading (as the project's ``notebook/inference.py`` does): the checkpoint's Hydra config
is read with OmegaConf, its rendering engine set to PyTorch3D, every ``_target_`` in it
checked to name a class of ``sam3d_objects``/``torch``/``torchvision``/``moge`` (the
config is code), and instantiated into the ``InferencePipelinePointMap``. A run passes
the RGBA image (the mask in the alpha channel) and the view's depth as a pointmap in
PyTorch3D camera axes (x left, y up, z forward; metres, NaN where invalid), so the
layout it returns (rotation quaternion ``w, x, y, z``, translation, scale) is metric.

The returned mesh (``out["glb"]``, glTF axes) is taken to the camera frame as the seed's
Go2 demo does (flip z, y-up to z-up, scale, rotate, translate, PyTorch3D to OpenCV axes)
and to the world with the view's pose. The growth stage then fits its pose and scale to
the observations by the usual registration.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from assetmap.growth.protocol import GeneratedMesh, GenerationError, Observation, View

log = logging.getLogger(__name__)

PACKAGES = ("sam3d_objects", "torch", "omegaconf", "hydra", "pytorch3d")
"""Import names the adapter needs (SAM 3D Objects' own install brings the others)."""
ALLOWED_TARGETS = ("sam3d_objects", "torch", "torchvision", "moge")
"""Top-level modules a checkpoint config may instantiate (its ``_target_`` entries)."""
INSTALL_HINT = ("install SAM 3D Objects by its setup (github.com/facebookresearch/sam-3d-objects, doc/setup.md: "
                "a CUDA machine with PyTorch3D and Kaolin); it is not on PyPI")
WEIGHTS_HINT = ("download the gated checkpoint from huggingface.co/facebook/sam-3d-objects (checkpoints/hf: "
                "pipeline.yaml and its weight files) on a machine with hub access")

# Axis changes of the seed's Go2 demo (row vectors: p @ M).
_FLIP_Z = np.diag([1.0, 1.0, -1.0])
_YUP_TO_ZUP = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
_P3D_TO_CV = np.diag([-1.0, -1.0, 1.0])


@dataclass
class Sam3dConfig:
    """SAM 3D Objects (generator ``sam3d``)."""

    weights: Path | None = None
    """The checkpoint's pipeline.yaml or its folder (None: sam-3d-objects/pipeline.yaml in
    $ASSETMAP_WEIGHTS or ~/.cache/assetmap/weights)."""
    seed: int = 42
    """Seed of the model's sampling (the seed paper's demo used 42)."""
    use_pointmap: bool = True
    """Give the model the view's depth (metric layout); False: it estimates depth itself."""
    compile: bool = False
    """torch.compile the model (slow start, faster runs)."""
    min_mask_pixels: int = 200
    """Fewest mask pixels of the best view to run on."""


def weights_request(config: Sam3dConfig):
    """The :class:`~assetmap.weights.WeightsRequest` of the checkpoint's ``pipeline.yaml``."""
    from assetmap.weights import WeightsRequest

    configured = config.weights
    if configured is not None and Path(configured).suffix != ".yaml":
        configured = Path(configured) / "pipeline.yaml"
    return WeightsRequest("SAM 3D Objects checkpoint config", "sam-3d-objects/pipeline.yaml", configured,
                          WEIGHTS_HINT)


class Sam3dGenerator:
    """The ``sam3d`` generator (see the module docstring).

    Args:
        config: the adapter's config.
        pipeline: the loaded ``InferencePipelinePointMap`` (or any object with its ``run``
            method: tests pass a stand-in). :meth:`from_config` loads the real one.
    """

    name = "sam3d"
    needs_images = True

    def __init__(self, config: Sam3dConfig, pipeline: Any):
        self.config = config
        self.pipeline = pipeline

    @classmethod
    def availability(cls, config):
        from assetmap.backends import Availability, package_missing

        missing = package_missing(*PACKAGES)
        if missing is not None:
            return Availability(False, f"package {missing!r} is not installed", INSTALL_HINT)
        return weights_request(config.growth.sam3d).availability()

    @classmethod
    def from_config(cls, config, context) -> Sam3dGenerator:
        from assetmap.backends import BackendUnavailable

        avail = cls.availability(config)
        if not avail:
            raise BackendUnavailable(f"generator backend 'sam3d' cannot load: {avail.reason}; {avail.hint}")
        cfg = config.growth.sam3d
        return cls(cfg, load_pipeline(weights_request(cfg).require(), cfg.compile))

    def generate(self, observation: Observation) -> GeneratedMesh:
        """The model's mesh of the best view of the object, in the world frame."""
        cfg = self.config
        view = best_view(observation.views)
        if view is None or view.rgb is None or int(view.mask.sum()) < cfg.min_mask_pixels:
            raise GenerationError(f"slot {observation.slot_id}: no view with an image and a mask of "
                                  f"{cfg.min_mask_pixels} pixels")
        rgba = np.concatenate([view.rgb[..., :3], (view.mask.astype(np.uint8) * 255)[..., None]], axis=-1)
        pointmap = _as_tensor(pointmap_p3d(view.depth_m, view.K)) if cfg.use_pointmap else None
        try:
            out = self.pipeline.run(rgba, None, cfg.seed, stage1_only=False, with_mesh_postprocess=False,
                                    with_texture_baking=False, with_layout_postprocess=True, use_vertex_color=True,
                                    stage1_inference_steps=None, pointmap=pointmap)
        except (RuntimeError, ValueError) as e:  # a failed model run (out of memory, an empty mask)
            raise GenerationError(f"slot {observation.slot_id}: SAM 3D Objects failed: {e}") from e
        mesh = out.get("glb") if isinstance(out, dict) else None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise GenerationError(f"slot {observation.slot_id}: SAM 3D Objects returned no mesh")
        cam = mesh_to_camera(np.asarray(mesh.vertices, np.float64), _numpy(out["rotation"]),
                             _numpy(out["translation"]), _numpy(out["scale"]))
        world = cam @ view.T_world_cam[:3, :3].T + view.T_world_cam[:3, 3]
        result = trimesh.Trimesh(world, np.asarray(mesh.faces), process=False)
        colors = getattr(mesh.visual, "vertex_colors", None)
        if colors is not None and len(colors) == len(world):
            result.visual = trimesh.visual.ColorVisuals(result, vertex_colors=np.asarray(colors))
        if result.volume < 0:
            result.invert()
        return GeneratedMesh(result, self.name, {"frame": int(view.frame), "mask_pixels": int(view.mask.sum()),
                                                 "pointmap": bool(cfg.use_pointmap), "seed": int(cfg.seed)})


def load_pipeline(config_path: Path, compile_model: bool = False) -> Any:
    """Load SAM 3D Objects' inference pipeline from its checkpoint config (see the module
    docstring). Raises :class:`~assetmap.backends.BackendUnavailable` without a CUDA GPU."""
    from assetmap.backends import BackendUnavailable
    from assetmap.weights import offline

    offline()
    os.environ.setdefault("LIDRA_SKIP_INIT", "true")  # the package's own start-up hooks stay off
    import torch

    if not torch.cuda.is_available():
        raise BackendUnavailable("generator backend 'sam3d' cannot load: no CUDA GPU (SAM 3D Objects runs on a GPU "
                                 "with 32 GB or more); use --generator observed on this machine")
    import sam3d_objects  # noqa: F401  (registers the classes the config names)
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    config = OmegaConf.load(str(config_path))
    config.rendering_engine = "pytorch3d"
    config.compile_model = bool(compile_model)
    config.workspace_dir = str(Path(config_path).parent)
    check_targets(OmegaConf.to_container(config, resolve=False), str(config_path))
    log.info("loading SAM 3D Objects from %s", config_path)
    return instantiate(config)


def check_targets(node: Any, where: str) -> None:
    """Refuse a checkpoint config that would instantiate anything outside :data:`ALLOWED_TARGETS`."""
    stack = [node]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            target = item.get("_target_")
            if target is not None and str(target).split(".", 1)[0] not in ALLOWED_TARGETS:
                raise ValueError(f"{where}: refusing to instantiate {target!r} (allowed: {', '.join(ALLOWED_TARGETS)})")
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)


def best_view(views: list[View]) -> View | None:
    """The view with an image whose mask is largest."""
    with_images = [v for v in views if v.rgb is not None]
    return max(with_images, key=lambda v: int(v.mask.sum()), default=None)


def pointmap_p3d(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(h, w, 3) float32 pointmap of a depth image in PyTorch3D camera axes (x left, y
    up, z forward), metres, NaN where the depth is invalid."""
    h, w = depth_m.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = np.where(depth_m > 0, depth_m, np.nan).astype(np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([-x, -y, z], axis=-1).astype(np.float32)


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a unit quaternion ``(w, x, y, z)`` (PyTorch3D's order)."""
    w, x, y, z = np.asarray(q, np.float64).reshape(-1)[:4] / np.linalg.norm(np.asarray(q, np.float64).reshape(-1)[:4])
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def mesh_to_camera(vertices_gltf: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                   scale: np.ndarray) -> np.ndarray:
    """(N, 3) OpenCV camera-frame vertices of a SAM 3D mesh from its glTF-axes vertices
    and layout (quaternion, translation, scale), as the seed's Go2 demo composes them:
    flip z, y-up to z-up, then PyTorch3D's scale, rotate, translate (row vectors), then
    PyTorch3D to OpenCV camera axes."""
    s = float(np.asarray(scale, np.float64).reshape(-1)[0])
    R = quaternion_matrix(rotation)
    t = np.asarray(translation, np.float64).reshape(-1)[:3]
    p = vertices_gltf @ _FLIP_Z @ _YUP_TO_ZUP
    p = (p * s) @ R + t
    return p @ _P3D_TO_CV


def _numpy(x: Any) -> np.ndarray:
    """A torch tensor (or anything array-like) as a numpy array."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, np.float64)


def _as_tensor(pointmap: np.ndarray) -> Any:
    """The pointmap as a torch tensor when torch is installed (the model's input), else as it is."""
    try:
        import torch
    except ImportError:
        return pointmap
    return torch.from_numpy(pointmap)

