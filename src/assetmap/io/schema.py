"""Schemas (pydantic models) of the JSON files the readers take in.

The folder format's ``sequence.json``, its ``frames.jsonl`` journal lines and
``gt/poses.json`` (``docs/format-sequence.md``), and a TUM folder's ``intrinsics.json``
(``docs/datasets.md``). ``validate(model, data, path)`` checks parsed JSON against a
model and turns the first problem into a ``ValueError`` that names the file and the
key path (``frames[3].rgb``). Types are strict: ``"1000"`` is not a number and ``1`` is
not ``true``.
"""

from __future__ import annotations

from pathlib import PurePosixPath
from typing import Annotated, Any, Literal, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, FiniteFloat, ValidationError

SEQUENCE_SCHEMA = "assetmap.sequence/1"
GT_POSES_SCHEMA = "assetmap.gt_poses/1"

#: Largest image side accepted, pixels (a corrupt header must not allocate gigabytes).
MAX_IMAGE_SIDE = 16384


def _relative_path(value: str) -> str:
    p = PurePosixPath(value.replace("\\", "/"))
    if not value or p.is_absolute() or ".." in p.parts:
        raise ValueError("must be a path inside the sequence folder (relative, no '..')")
    if "\x00" in value:
        raise ValueError("contains a NUL character")
    return value


RelPath = Annotated[str, AfterValidator(_relative_path)]
Row4 = Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]
Matrix4 = Annotated[list[Row4], Field(min_length=4, max_length=4)]
"""A 4 x 4 row-major matrix of finite numbers."""


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="ignore", frozen=True)


class IntrinsicsModel(_Strict):
    """Pinhole intrinsics, pixels."""

    width: Annotated[int, Field(ge=1, le=MAX_IMAGE_SIDE)]
    """Image width, pixels."""
    height: Annotated[int, Field(ge=1, le=MAX_IMAGE_SIDE)]
    """Image height, pixels."""
    fx: Annotated[FiniteFloat, Field(gt=0)]
    """Focal length along x, pixels."""
    fy: Annotated[FiniteFloat, Field(gt=0)]
    """Focal length along y, pixels."""
    cx: FiniteFloat
    """Principal point x, pixels."""
    cy: FiniteFloat
    """Principal point y, pixels."""


class FrameEntryModel(_Strict):
    """One entry of ``sequence.json``'s ``frames`` (and one journal line)."""

    index: Annotated[int, Field(ge=0)] | None = None
    """0-based position in the sequence (default: the entry's position)."""
    stamp: FiniteFloat | None = None
    """Capture time, seconds (default: the index)."""
    rgb: RelPath
    """Colour PNG, relative to the sequence folder."""
    depth: RelPath
    """Depth PNG, relative to the sequence folder."""
    T_world_cam: Matrix4
    """Camera-to-world pose handed to the mapper."""
    instances: RelPath | None = None
    """Optional ground-truth instance mask PNG."""


class SequenceModel(_Strict):
    """``sequence.json`` (schema ``assetmap.sequence/1``)."""

    schema_: Literal["assetmap.sequence/1"] = Field(alias="schema")
    """Always ``assetmap.sequence/1``."""
    name: str = ""
    """Sequence name."""
    source: str = ""
    """Where the data came from."""
    complete: bool = True
    """False while a writer is open, or after it was interrupted or failed."""
    error: str | None = None
    """Why the writer stopped, when it failed (an incomplete sequence only)."""
    intrinsics: IntrinsicsModel
    """Intrinsics of every frame."""
    depth_scale: Annotated[FiniteFloat, Field(gt=0, le=1e6)] = 1000.0
    """Depth PNG units per metre."""
    metadata: dict[str, Any] = Field(default_factory=dict)
    """Free-form JSON object."""
    frames: list[FrameEntryModel]
    """The frames, in time order."""


class GtPoseModel(_Strict):
    index: Annotated[int, Field(ge=0)]
    stamp: FiniteFloat | None = None
    T_world_cam: Matrix4


class GtPosesModel(_Strict):
    """``gt/poses.json`` (schema ``assetmap.gt_poses/1``)."""

    schema_: Literal["assetmap.gt_poses/1"] = Field(alias="schema")
    frames: list[GtPoseModel]


class TumIntrinsicsModel(IntrinsicsModel):
    """A TUM folder's optional ``intrinsics.json``: intrinsics and the depth scale."""

    depth_scale: Annotated[FiniteFloat, Field(gt=0, le=1e6)] | None = None
    """Raw depth units per metre (TUM: 5000)."""


M = TypeVar("M", bound=BaseModel)


def validate(model: type[M], data: Any, path: Any, line: int | None = None) -> M:
    """``model`` from parsed JSON ``data``; ``ValueError`` naming ``path`` (and ``line``).

    The message gives the key path of the first problem and how many more there are.
    """
    try:
        return model.model_validate(data)
    except ValidationError as e:
        errors = e.errors(include_url=False)
        first = errors[0]
        where = f"{path}:{line}" if line is not None else f"{path}"
        loc = _loc(first["loc"])
        got = first.get("input")
        shown = "" if isinstance(got, (dict, list)) else f" (got {_short(got)})"
        more = f"; {len(errors) - 1} more problems" if len(errors) > 1 else ""
        raise ValueError(f"{where}: {loc + ': ' if loc else ''}{first['msg']}{shown}{more}") from None


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + ("schema" if part == "schema_" else str(part))
    return out


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
