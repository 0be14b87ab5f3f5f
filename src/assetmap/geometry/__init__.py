"""Geometry helpers: rigid transforms, cameras, voxels and oriented boxes."""

from assetmap.geometry.boxes import OrientedBox, intersection_volume, iou3d
from assetmap.geometry.camera import CameraIntrinsics, pixel_rays, project_points, unproject_depth
from assetmap.geometry.se3 import (
    check_transform,
    compose,
    invert,
    make_transform,
    rot_z,
    transform_points,
    wrap_angle,
    yaw_of,
    yaw_transform,
)
from assetmap.geometry.voxels import voxel_downsample, voxel_keys

__all__ = [
    "CameraIntrinsics",
    "OrientedBox",
    "check_transform",
    "compose",
    "intersection_volume",
    "invert",
    "iou3d",
    "make_transform",
    "pixel_rays",
    "project_points",
    "rot_z",
    "transform_points",
    "unproject_depth",
    "voxel_downsample",
    "voxel_keys",
    "wrap_angle",
    "yaw_of",
    "yaw_transform",
]
