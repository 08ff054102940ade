"""Type stubs of the Rust extension ``gcls._gcls`` (python/src/lib.rs). Use the wrappers in
``gcls`` (same names, friendlier arguments); these are their raw forms."""

from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import numpy.typing as npt

VERSION: str
MASK_REASONS: List[Tuple[int, str]]
MEASURE_REASONS: List[Tuple[int, str]]
CAL_REASONS: List[Tuple[int, str]]

def device_name(device: str = "auto") -> str:
    """The device "auto", "gpu" or "cpu" resolves to, as the CLI's summaries name it."""

def patterns(
    projector: Tuple[int, int],
    axes: List[str],
    period: int,
    line_width: int,
    inverse: bool,
    gray_only_unit: Optional[int],
    device: str,
) -> Tuple[npt.NDArray[np.uint8], str, str]:
    """Projector frames (F x H x W uint8), the pattern set as JSON, the roles as JSON."""

def decode(frames: np.ndarray, manifest_json: str, device: str, thresholds: Dict[str, Optional[float]]) -> Dict[str, Any]:
    """Decodes F x H x W uint8/uint16 frames with a stack.json document: dict of axes (coord_px,
    sigma_px, stripe), mask, modulation_lsb, timings (JSON text), total_s, device."""

def decode_summary(result: Dict[str, Any], manifest_json: str, thresholds: Dict[str, Optional[float]]) -> str:
    """The CLI's summary.json (JSON text) of a ``decode`` result dict."""

def decode_stack(path: str, device: str, thresholds: Dict[str, Optional[float]], out: Optional[str] = None) -> Dict[str, Any]:
    """Reads and decodes a stack directory as ``gcls decode`` does; with ``out`` also writes
    the CLI's output directory."""

def _time_library_decode(frames: np.ndarray, manifest_json: str, device: str, repeats: int) -> List[float]:
    """Seconds per repeat of the library's own in-memory decode of the same frames."""

def synth(
    scene_toml: Optional[str],
    scene_json: Optional[str],
    name: str,
    base: str,
    device: str,
    out: Optional[str] = None,
    scene_path: Optional[str] = None,
) -> Dict[str, Any]:
    """Renders a scene (TOML text, the same document as JSON, or a scene file the library
    reads): frames, manifest (JSON), truth maps, device, timings (JSON)."""

def read_text(path: str, what: str) -> str:
    """A text file read through the CLI's checks (a regular file, at most 16 MiB, UTF-8);
    ``what`` names its role in errors."""

def check_memory(field: str, what: str, bytes: int) -> None:
    """Raises ValueError when ``bytes`` for ``what`` exceed the memory this process may use
    (``GCLS_MEMORY_LIMIT_MB``, else what the machine has)."""

class Calibration:
    """A pixel-to-pixel calibration (the planes of a ``.gcal`` file); array properties are
    H x W copies, NaN where ``reason`` is not 0."""

    @staticmethod
    def read(path: str) -> "Calibration":
        """Reads a ``.gcal`` file (OSError if it cannot be read)."""
    def write(self, path: str) -> None:
        """Writes a ``.gcal`` file atomically."""
    @property
    def width(self) -> int:
        """Camera width (px)."""
    @property
    def height(self) -> int:
        """Camera height (px)."""
    @property
    def axis(self) -> Optional[str]:
        """The decoded axis of the code L: "columns" or "rows"."""
    @property
    def d_px(self) -> npt.NDArray[np.float32]:
        """d per pixel (projector px)."""
    @property
    def s_mm(self) -> npt.NDArray[np.float32]:
        """S per pixel (mm)."""
    @property
    def code_ref_px(self) -> npt.NDArray[np.float32]:
        """The reference plane's code per pixel (projector px)."""
    @property
    def residual_mm(self) -> npt.NDArray[np.float32]:
        """RMS height residual of the fit per pixel (mm)."""
    @property
    def reason(self) -> npt.NDArray[np.uint8]:
        """Reason per pixel (0 valid; gcls.CAL_REASONS)."""
    @property
    def x0_mm(self) -> Optional[npt.NDArray[np.float32]]:
        """Exploding vectors' origins (H x W x 3, mm), or None."""
    @property
    def v(self) -> Optional[npt.NDArray[np.float32]]:
        """Exploding vectors' directions (H x W x 3, mm per mm of height), or None."""
    @property
    def valid_fraction(self) -> float:
        """Fraction of pixels with a valid fit."""
    @property
    def meta_json(self) -> str:
        """The header's metadata (JSON text)."""

def calibrate(config: str, out: str, device: str) -> Tuple[Calibration, str]:
    """``gcls calibrate CONFIG -o OUT``: the calibration and the summary (JSON text)."""

def calibrate_planes(
    codes: Sequence[np.ndarray],
    heights_mm: Sequence[float],
    axis: str,
    xyz: Optional[Sequence[Optional[np.ndarray]]],
    device: str,
) -> Calibration:
    """Fits a calibration from H x W float32 code maps (projector px, NaN invalid) per plane."""

def measure(frames: np.ndarray, manifest_json: str, calibration: Calibration, device: str) -> Dict[str, Any]:
    """Height (mm), mask, xyz (mm) and the decode of in-memory frames."""

def measure_stack(stack: str, calib: str, out: str, device: str) -> Tuple[Dict[str, Any], str]:
    """``gcls measure STACK --calib CAL -o OUT``: the maps and the summary (JSON text)."""

def errormap(points: npt.NDArray[np.float32], mesh: str) -> Tuple[npt.NDArray[np.float32], str]:
    """Signed point-to-mesh distances (mm) in the points' leading shape, and statistics (JSON)."""
