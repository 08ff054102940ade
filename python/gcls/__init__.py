"""gcls from Python: structured-light scanning (Gray code + line shift) on numpy arrays.

Every function calls the Rust library ``gcls`` (the extension module ``gcls._gcls``); the
kernels run on the GPU (wgpu: Vulkan, or lavapipe on the CPU) or on their multi-threaded CPU
twins, with the GIL released. Results are the same numbers, bit for bit, as the ``gcls`` CLI's
``.npy`` outputs for the same input.

* :func:`patterns` -- the projector frames of a pattern set and their roles.
* :func:`decode` / :func:`decode_stack` -- per-pixel projector coordinates, sigma, mask.
* :func:`synth` -- a synthetic scan of a scene, with exact ground truth.
* :func:`calibrate` / :func:`calibrate_planes` -- pixel-to-pixel calibration.
* :func:`measure` / :func:`measure_stack` -- height map and world points.
* :func:`errormap` -- signed point-to-mesh distances against a CAD mesh.
* :mod:`gcls.batch` -- dataset synthesis and batch decoding on Ray (``pip install gcls[ray]``).

Bad shapes, dtypes and parameters raise ``ValueError``; files that cannot be read raise
``OSError``; both carry the library's message.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _gcls
from ._gcls import Calibration

__all__ = [
    "CAL_REASONS",
    "Calibration",
    "DecodeResult",
    "MASK_REASONS",
    "MEASURE_REASONS",
    "MeasureResult",
    "Patterns",
    "Synth",
    "AxisMaps",
    "calibrate",
    "calibrate_planes",
    "decode",
    "decode_stack",
    "device_name",
    "errormap",
    "measure",
    "measure_stack",
    "patterns",
    "stack_manifest",
    "synth",
]

__version__: str = _gcls.VERSION

#: Decode mask codes and their names, as in ``mask.png`` and ``summary.json``.
MASK_REASONS: Dict[int, str] = dict(_gcls.MASK_REASONS)
#: Measurement mask codes and their names.
MEASURE_REASONS: Dict[int, str] = dict(_gcls.MEASURE_REASONS)
#: Calibration reason codes and their names.
CAL_REASONS: Dict[int, str] = dict(_gcls.CAL_REASONS)

PathLike = Union[str, "os.PathLike[str]"]


def device_name(device: str = "auto") -> str:
    """The device ``device`` ("auto", "gpu" or "cpu") resolves to, as the CLI names it.

    ``auto`` picks a hardware GPU, then a software adapter (lavapipe), then the CPU twins;
    ``gpu`` fails without an adapter, and so does ``auto`` when ``GCLS_REQUIRE_GPU=1``.
    """
    return _gcls.device_name(device)


# ---------------------------------------------------------------------------------------------
# Patterns and manifests.


@dataclass
class Patterns:
    """The projector frames of a pattern set.

    Attributes:
        frames: F x H x W uint8 (255 lit, 0 dark), in projection order.
        roles: one dict per frame, e.g. ``{"role": "gray", "axis": "columns", "bit": 3,
            "inverse": False}``, as ``patterns.json`` lists them.
        pattern: the pattern set (projector size, axes, periods), as ``patterns.json``'s
            ``pattern`` field.
    """

    frames: np.ndarray
    roles: List[Dict[str, Any]]
    pattern: Dict[str, Any]

    def manifest(self, camera: Tuple[int, int], bit_depth: int = 8) -> Dict[str, Any]:
        """The stack manifest of camera frames of these patterns, captured in this order.

        Args:
            camera: camera (width, height) in px.
            bit_depth: significant bits per sample: 8 (uint8 frames), 10, 12 or 16 (uint16).
        """
        return stack_manifest(self.pattern, self.roles, camera, bit_depth)


def patterns(
    projector: Tuple[int, int] = (1920, 1080),
    axes: Sequence[str] = ("columns",),
    period: int = 8,
    line_width: int = 2,
    inverse: bool = True,
    gray_only_unit: Optional[int] = None,
    device: str = "auto",
) -> Patterns:
    """Renders the GCLS projector frames, as ``gcls patterns`` does.

    Args:
        projector: projector (width, height) in px.
        axes: coded axes, "columns" and/or "rows".
        period: line period in projector px (the Gray-code step equals it).
        line_width: line width in projector px.
        inverse: include the inverse Gray frames.
        gray_only_unit: plain Gray code without line shift, with this many px per code step.
        device: "auto", "gpu" or "cpu".

    Returns:
        :class:`Patterns` with the F x H x W uint8 frames and their roles.
    """
    if isinstance(axes, str):
        axes = [a.strip() for a in axes.split(",")]
    frames, set_json, roles_json = _gcls.patterns(
        tuple(projector), list(axes), period, line_width, inverse, gray_only_unit, device
    )
    return Patterns(frames=frames, roles=json.loads(roles_json), pattern=json.loads(set_json))


def stack_manifest(
    pattern: Mapping[str, Any],
    roles: Sequence[Mapping[str, Any]],
    camera: Tuple[int, int],
    bit_depth: int = 8,
) -> Dict[str, Any]:
    """A ``stack.json`` document for in-memory frames: frame i has role ``roles[i]``.

    Args:
        pattern: the pattern set (``Patterns.pattern`` or ``patterns.json``'s ``pattern``).
        roles: one role dict per frame, in the order the frames are stacked.
        camera: camera (width, height) in px.
        bit_depth: 8, 10, 12 or 16.
    """
    frames = []
    for i, r in enumerate(roles):
        entry = {k: v for k, v in r.items() if k != "file"}
        entry["file"] = r.get("file", f"frame{i:03d}")
        frames.append(entry)
    return {
        "format": "gcls-stack",
        "version": 1,
        "camera": {"width": int(camera[0]), "height": int(camera[1]), "bit_depth": int(bit_depth)},
        "pattern": dict(pattern),
        "frames": frames,
    }


def _manifest_json(spec: Any, frames: np.ndarray, bit_depth: Optional[int]) -> str:
    """The manifest (as JSON text) for ``frames`` from what the caller gave: a
    :class:`Patterns`, a ``stack.json`` / ``patterns.json`` dict, or the path of either."""
    if not (isinstance(frames, np.ndarray) and frames.ndim == 3):
        # The extension names the shape and dtype it expected.
        shape = (1, 1)
    else:
        shape = (frames.shape[2], frames.shape[1])
    if bit_depth is not None:
        depth = bit_depth
    elif isinstance(frames, np.ndarray) and frames.dtype == np.uint16:
        depth = 16
    else:
        depth = 8
    if isinstance(spec, Patterns):
        return json.dumps(spec.manifest(shape, depth))
    if isinstance(spec, (str, os.PathLike)):
        path = Path(spec)
        if path.is_dir():
            for name in ("stack.json", "patterns.json"):
                if (path / name).is_file():
                    path = path / name
                    break
        # The CLI's reader: a regular file (a FIFO or a device is refused before it is
        # opened), at most 16 MiB, UTF-8; OSError or ValueError naming the file.
        text = _gcls.read_text(os.fspath(path), "the stack manifest")
        try:
            spec = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not JSON: {e}") from e
    if not isinstance(spec, Mapping):
        raise ValueError(
            "roles_or_manifest must be a gcls.Patterns, a stack.json or patterns.json dict, "
            f"or the path of one; got {type(spec).__name__}"
        )
    if spec.get("format", "gcls-patterns") == "gcls-patterns" and "pattern" in spec and "frames" in spec:
        return json.dumps(stack_manifest(spec["pattern"], spec["frames"], shape, depth))
    if "format" in spec:
        # A stack manifest: the library validates it (and names what is wrong).
        m = dict(spec)
        if bit_depth is not None:
            m["camera"] = dict(m.get("camera", {}), bit_depth=bit_depth)
        return json.dumps(m)
    raise ValueError(
        "roles_or_manifest: expected a gcls-stack manifest (format 'gcls-stack') or a dict "
        f"with 'pattern' and 'frames' (patterns.json); got keys {sorted(spec)}"
    )


def _frames(frames: Any) -> Any:
    """A C-contiguous view of ``frames`` where it is one already (no copy), else a copy, made
    only when it fits the memory limit (``GCLS_MEMORY_LIMIT_MB``, else what the machine has):
    a broadcast or strided view of a small array can stand for a copy of many GB."""
    if isinstance(frames, np.ndarray) and frames.ndim == 3 and not frames.flags.c_contiguous:
        if frames.dtype in (np.uint8, np.uint16):
            _gcls.check_memory(
                "frames",
                f"a C-contiguous copy of the {frames.dtype} frames of shape {tuple(frames.shape)} "
                "(the array given is a strided or broadcast view)",
                int(frames.size) * frames.dtype.itemsize,
            )
            return np.ascontiguousarray(frames)
    return frames


# ---------------------------------------------------------------------------------------------
# Decode.


@dataclass
class AxisMaps:
    """The decoded maps of one axis (H x W each).

    Attributes:
        coord_px: projector coordinate (float32, projector px; column c spans [c, c+1)),
            NaN where masked.
        sigma_px: its standard uncertainty (float32, px), NaN where masked.
        stripe: the Gray stripe index (uint32), 2**32 - 1 where not decoded.
    """

    coord_px: np.ndarray
    sigma_px: np.ndarray
    stripe: np.ndarray


@dataclass
class DecodeResult:
    """Everything decoded from one stack.

    Attributes:
        axes: maps per coded axis, keyed "columns" / "rows".
        mask: uint8 H x W reason per pixel (0 valid; names in ``mask_reasons``).
        modulation_lsb: float32 H x W white - black (LSB).
        summary: the CLI's ``summary.json`` (valid fraction, counts per reason, thresholds,
            timings, device), computed on first access.
        mask_reasons: code -> name of the mask reasons.
    """

    axes: Dict[str, AxisMaps]
    mask: np.ndarray
    modulation_lsb: np.ndarray
    _summary: Any = field(default=None, repr=False)
    mask_reasons: Dict[int, str] = field(default_factory=lambda: dict(MASK_REASONS))

    @property
    def summary(self) -> Dict[str, Any]:
        """The CLI's ``summary.json`` of this decode, computed on first access (statistics over
        every map: a good part of a decode's time, so :func:`decode` leaves it until asked)."""
        if callable(self._summary):
            self._summary = self._summary()
        return self._summary

    @property
    def valid(self) -> np.ndarray:
        """Boolean H x W: the pixels that decoded (mask 0)."""
        return self.mask == 0

    def __getitem__(self, axis: str) -> AxisMaps:
        return self.axes[axis]


def _decode_result(d: Dict[str, Any], summary: Any = None) -> DecodeResult:
    return DecodeResult(
        axes={k: AxisMaps(**v) for k, v in d["axes"].items()},
        mask=d["mask"],
        modulation_lsb=d["modulation_lsb"],
        _summary=json.loads(d["summary"]) if summary is None else summary,
    )


def decode(
    frames: np.ndarray,
    roles_or_manifest: Any,
    device: str = "auto",
    bit_depth: Optional[int] = None,
    **thresholds: Optional[float],
) -> DecodeResult:
    """Decodes frames held in memory, as ``gcls decode`` decodes a stack.

    Args:
        frames: F x H x W uint8 (8-bit camera) or uint16 (10, 12 or 16 bits), frame i in the
            role the manifest gives entry i. A C-contiguous array is read in place.
        roles_or_manifest: a :class:`Patterns` (frames captured in projection order), a
            ``stack.json`` dict (format "gcls-stack"), a ``patterns.json`` dict, or the path of
            a stack directory / either file.
        device: "auto", "gpu" or "cpu".
        bit_depth: significant bits of uint16 frames (10, 12 or 16; default 16 for uint16,
            8 for uint8), when the manifest does not say.
        **thresholds: the decoder's thresholds by their library names (``None`` keeps the
            default): ``min_contrast_lsb``, ``saturation_lsb``, ``min_bit_margin_lsb``,
            ``read_noise_lsb``, ``shot_noise_lsb_per_lsb``, ``switch_ratio``,
            ``switch_far_ratio``, ``switch_reach_sigmas``, ``consistency_ratio``,
            ``min_line_ratio``, ``assumed_blur_px``, ``gray_edge_blur_px``, ``mixed_max_chi2``,
            ``edge_jump_px`` (projector px; 0: off), ``gray_edge_level`` (a fraction of the contrast, or ``"auto"``: measured),
            ``settle_radius_px`` (camera px, a whole number; 0: no settling) and
            ``settle_tolerance_px`` (projector px).

    Returns:
        :class:`DecodeResult`.

    Raises:
        ValueError: frames of the wrong shape or dtype, a manifest that does not fit them, a
            bad threshold.
        OSError: a manifest path that cannot be read.
    """
    frames = _frames(frames)
    manifest = _manifest_json(roles_or_manifest, frames, bit_depth)
    d = _gcls.decode(frames, manifest, device, thresholds)
    return _decode_result(d, lambda: json.loads(_gcls.decode_summary(d, manifest, thresholds)))


def decode_stack(
    path: PathLike,
    device: str = "auto",
    out: Optional[PathLike] = None,
    **thresholds: Optional[float],
) -> DecodeResult:
    """Reads and decodes a stack directory (or its ``stack.json``) as ``gcls decode`` does.

    Args:
        path: stack directory or manifest.
        device: "auto", "gpu" or "cpu".
        out: if given, also write the CLI's output directory there (atomically).
        **thresholds: as for :func:`decode`.
    """
    return _decode_result(
        _gcls.decode_stack(os.fspath(path), device, thresholds, None if out is None else os.fspath(out))
    )


# ---------------------------------------------------------------------------------------------
# Synthesis.


@dataclass
class Synth:
    """A synthesized scan.

    Attributes:
        frames: F x H x W uint8 or uint16 camera frames, in the manifest's order.
        manifest: the ``stack.json`` document of the frames.
        truth: exact ground truth of the pixel centres: ``height_mm`` (H x W), ``xyz_mm``
            (H x W x 3, mm), ``normal`` (H x W x 3), ``projector_u_px`` / ``projector_v_px``
            (H x W, the decoder's convention), ``mask`` (uint8 bits: 1 hit, 2 sees the
            projector, 4 inside its frame, 8 in front of it); NaN where nothing is hit.
        device: the device that rendered it.
        timings: seconds per phase.
    """

    frames: np.ndarray
    manifest: Dict[str, Any]
    truth: Dict[str, np.ndarray]
    device: str
    timings: Dict[str, float]

    def decode(self, device: str = "auto", **thresholds: Optional[float]) -> DecodeResult:
        """:func:`decode` of these frames with their manifest."""
        return decode(self.frames, self.manifest, device=device, **thresholds)


def synth(
    scene: Union[PathLike, str, Mapping[str, Any]],
    device: str = "auto",
    out: Optional[PathLike] = None,
    base: Optional[PathLike] = None,
) -> Synth:
    """Renders the scan a rig records of a scene, with exact ground truth (``gcls synth``).

    Args:
        scene: a scene file path (``.toml``), the TOML text of one, or a dict of the same
            document (``{"rig": {"preset": "paper"}, "mesh": [{"part": "gauge"}], ...}``).
        device: "auto", "gpu" or "cpu".
        out: if given, also write the CLI's stack directory there (frames, ``stack.json``,
            ``truth/``), atomically.
        base: folder that relative paths in the scene (OBJ meshes, textures) are resolved
            against; default: the scene file's folder, else the current directory.

    Raises:
        ValueError: a scene that does not parse or validate (the message names the field).
        OSError: a scene path or a file it names that cannot be read.
    """
    toml_text: Optional[str] = None
    json_text: Optional[str] = None
    scene_path: Optional[str] = None
    if isinstance(scene, Mapping):
        json_text = json.dumps(scene)
        name = "<scene dict>"
        default_base = Path.cwd()
    elif isinstance(scene, os.PathLike) or (isinstance(scene, str) and "\n" not in scene and scene.endswith(".toml")):
        path = Path(scene)
        # Read by the library as the CLI reads a scene file (a regular file, at most 16 MiB).
        scene_path = os.fspath(path)
        name = str(path)
        default_base = path.parent
    elif isinstance(scene, str):
        toml_text = scene
        name = "<scene text>"
        default_base = Path.cwd()
    else:
        raise ValueError(f"scene must be a path, TOML text or a dict, got {type(scene).__name__}")
    d = _gcls.synth(
        toml_text,
        json_text,
        name,
        os.fspath(base) if base is not None else os.fspath(default_base),
        device,
        None if out is None else os.fspath(out),
        scene_path,
    )
    return Synth(
        frames=d["frames"],
        manifest=json.loads(d["manifest"]),
        truth=d["truth"],
        device=d["device"],
        timings=json.loads(d["timings"]),
    )


# ---------------------------------------------------------------------------------------------
# Calibration, measurement, error maps.


def calibrate(config: PathLike, out: PathLike, device: str = "auto") -> Tuple[Calibration, Dict[str, Any]]:
    """``gcls calibrate CONFIG.toml -o OUT``: decodes the plane stacks the config lists, fits
    d and S per pixel (and the exploding vectors where planes have XYZ) and writes ``OUT``
    (``.gcal``) and ``OUT.json``.

    Returns:
        The :class:`Calibration` and the summary dict (the CLI prints the same).
    """
    cal, summary = _gcls.calibrate(os.fspath(config), os.fspath(out), device)
    return cal, json.loads(summary)


def calibrate_planes(
    codes: Sequence[np.ndarray],
    heights_mm: Sequence[float],
    axis: str = "columns",
    xyz: Optional[Sequence[Optional[np.ndarray]]] = None,
    device: str = "auto",
) -> Calibration:
    """Fits a pixel-to-pixel calibration from decoded planes held in memory.

    Args:
        codes: one H x W float32 map per plane: the decoded coordinate along ``axis``
            (projector px), NaN where the decode is invalid
            (``np.where(r.valid, r[axis].coord_px, np.nan)``).
        heights_mm: the planes' heights above the reference (mm); one must be 0.
        axis: the decoded axis, "columns" or "rows".
        xyz: optional known world XYZ per plane (H x W x 3 float32, mm, NaN unknown; None for
            a plane without), for the exploding vectors.
        device: "auto", "gpu" or "cpu".
    """
    return _gcls.calibrate_planes(
        [np.ascontiguousarray(c, dtype=None) if isinstance(c, np.ndarray) else c for c in codes],
        [float(h) for h in heights_mm],
        axis,
        None if xyz is None else list(xyz),
        device,
    )


@dataclass
class MeasureResult:
    """A measured height map and point cloud.

    Attributes:
        height_mm: float32 H x W height above the reference plane (mm), NaN where masked.
        mask: uint8 H x W (0 valid; names in :data:`MEASURE_REASONS`).
        xyz_mm: float32 H x W x 3 world points (mm), NaN where masked; None without exploding
            vectors in the calibration.
        decode: the decode of the frames (None for :func:`measure_stack`).
        summary: the CLI's ``summary.json`` (:func:`measure_stack` only).
    """

    height_mm: np.ndarray
    mask: np.ndarray
    xyz_mm: Optional[np.ndarray]
    decode: Optional[DecodeResult] = None
    summary: Optional[Dict[str, Any]] = None

    def points(self) -> np.ndarray:
        """N x 3 float32 world points (mm) of the valid pixels with finite coordinates, in
        raster order (needs exploding vectors): ready for ``open3d.utility.Vector3dVector``."""
        if self.xyz_mm is None:
            raise ValueError("the calibration has no exploding vectors: no world X, Y (only height_mm)")
        p = self.xyz_mm.reshape(-1, 3)
        keep = (self.mask.reshape(-1) == 0) & np.isfinite(p).all(axis=1)
        return p[keep]


def _calibration(calib: Union[Calibration, PathLike]) -> Calibration:
    if isinstance(calib, Calibration):
        return calib
    return Calibration.read(os.fspath(calib))


def measure(
    frames: np.ndarray,
    roles_or_manifest: Any,
    calib: Union[Calibration, PathLike],
    device: str = "auto",
    bit_depth: Optional[int] = None,
) -> MeasureResult:
    """Measures frames held in memory: decode (default thresholds, as ``gcls measure``), then
    ``h = L*S/(d+L)`` per pixel and the world points ``X0 + h*V``.

    Args:
        frames, roles_or_manifest, bit_depth: as for :func:`decode`.
        calib: a :class:`Calibration` or the path of a ``.gcal`` file.
        device: "auto", "gpu" or "cpu".
    """
    frames = _frames(frames)
    manifest = _manifest_json(roles_or_manifest, frames, bit_depth)
    d = _gcls.measure(frames, manifest, _calibration(calib), device)
    dec = d["decode"]
    dec_result = _decode_result(dec, {})
    return MeasureResult(d["height_mm"], d["mask"], d["xyz_mm"], dec_result)


def measure_stack(stack: PathLike, calib: PathLike, out: PathLike, device: str = "auto") -> MeasureResult:
    """``gcls measure STACK --calib CAL -o OUT``: writes the CLI's outputs (height, mask,
    ``points.ply``, ``xyz.npy``, preview, summary) and returns the same maps."""
    d, summary = _gcls.measure_stack(os.fspath(stack), os.fspath(calib), os.fspath(out), device)
    return MeasureResult(d["height_mm"], d["mask"], d["xyz_mm"], None, json.loads(summary))


def errormap(points: np.ndarray, mesh: PathLike) -> Tuple[np.ndarray, Dict[str, Any]]:
    """Signed point-to-mesh distances (mm, + outside the mesh) against a CAD mesh.

    Args:
        points: float32 array of shape (..., 3), world mm (``MeasureResult.xyz_mm`` or
            ``.points()``); NaN points give NaN.
        mesh: a scene file (``.toml``: all its meshes, world mm) or a Wavefront OBJ.

    Returns:
        The distances in the points' leading shape (float32 mm) and their statistics
        (count, mean, std, RMS, max |e|, percentiles; as ``errormap.json``).
    """
    errors, stats = _gcls.errormap(points, os.fspath(mesh))
    return errors, json.loads(stats)
