"""Dataset-scale synthesis and batch decoding on Ray (``pip install gcls[ray]``).

One Ray task per scan (``ray.remote``, with ``num_gpus`` where the cluster has GPUs); Ray
schedules, retries tasks whose worker died (``max_retries``) and those that raised an
``OSError`` or ``RuntimeError`` (a device lost, a full disk). Every scan directory is staged
under a hidden name and renamed into place when complete, so a directory ``scan_NNNNNN`` is
either complete or absent; a rerun skips the scans that exist, and a retried task whose scan
another attempt already finished discards its own copy. Scans are drawn from a spec (a TOML
file or a dict) with one random generator per scan, seeded by ``(spec seed, scan index)``: the
same spec gives the same dataset, whatever the order, the worker or the number of retries.

The spec::

    seed = 1                    # scan i draws from numpy.random.default_rng([seed, i])
    count = 100                 # scans, unless synth_dataset(n=...) says otherwise
    device = "auto"             # where each scan renders: auto, gpu, cpu

    [scene]                     # the base scene: any scene-file keys (rig, light, sensor,
    supersampling = 1           # patterns, mesh); the drawn part is appended to its meshes
    [scene.rig]
    preset = "paper"

    [draw]                      # what varies; ranges [lo, hi] are drawn uniformly
    parts = ["gauge", "stepped", "sphere"]          # one part per scan
    translate_mm = [[-20, 20], [-20, 20], [0, 10]]  # per component
    rotate_deg = [[0, 0], [0, 0], [-30, 30]]
    albedo = [0.4, 0.9]
    read_noise_e = [4, 12]                           # sensor noise
    full_well_e = [8000, 20000]
    [[draw.patterns]]                                # one pattern set per scan
    axes = ["columns"]
    period_px = 8
    [[draw.patterns]]
    axes = ["columns", "rows"]
    period_px = 16

Without Ray (``serial=True``) the same per-scan function runs in a plain loop, in process.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import numpy as np

PathLike = Union[str, "os.PathLike[str]"]

#: Name of the record each scan directory carries beside the stack (index, seed, the draws
#: and the scene as rendered).
SCAN_RECORD = "scan.json"


def _toml_loads(text: str) -> Dict[str, Any]:
    try:
        import tomllib  # Python >= 3.11
    except ModuleNotFoundError:  # pragma: no cover - Python 3.9/3.10
        import tomli as tomllib  # type: ignore[no-redef]
    return tomllib.loads(text)


def load_spec(spec: Union[PathLike, Mapping[str, Any]]) -> Dict[str, Any]:
    """The spec as a dict, with ``_base`` set to the folder its relative paths resolve against.

    Raises:
        OSError: a spec path that cannot be read.
        ValueError: a spec that does not parse, or an unknown key.
    """
    if isinstance(spec, Mapping):
        d = copy.deepcopy(dict(spec))
        d.setdefault("_base", os.getcwd())
    else:
        path = Path(spec)
        from . import _gcls

        # The CLI's reader: a regular file, at most 16 MiB, UTF-8 (OSError / ValueError).
        text = _gcls.read_text(os.fspath(path), "the dataset spec")
        try:
            d = _toml_loads(text)
        except Exception as e:  # tomllib.TOMLDecodeError
            raise ValueError(f"{path}: {e}") from e
        d["_base"] = str(path.resolve().parent)
    known = {"seed", "count", "device", "scene", "draw", "_base"}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"spec: unknown keys {unknown} (expected {sorted(known - {'_base'})})")
    draw = d.get("draw", {})
    known_draw = {"parts", "translate_mm", "rotate_deg", "albedo", "read_noise_e", "full_well_e", "patterns"}
    unknown = sorted(set(draw) - known_draw)
    if unknown:
        raise ValueError(f"spec [draw]: unknown keys {unknown} (expected {sorted(known_draw)})")
    if not isinstance(d.get("scene", {}), Mapping):
        raise ValueError("spec: scene must be a table of scene-file keys")
    return d


def _uniform(rng: np.random.Generator, r: Any, name: str) -> float:
    lo, hi = (float(r[0]), float(r[1])) if isinstance(r, (list, tuple)) else (float(r), float(r))
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        raise ValueError(f"spec [draw] {name}: expected a range [lo, hi] with lo <= hi, got {r!r}")
    return float(rng.uniform(lo, hi)) if hi > lo else lo


def draw_scene(spec: Mapping[str, Any], index: int) -> Dict[str, Any]:
    """The scene document of scan ``index``: the spec's base scene with this scan's draws.

    Returns a dict with ``scene`` (a scene document for :func:`gcls.synth`) and ``draws``
    (what was drawn).
    """
    seed = int(spec.get("seed", 1))
    rng = np.random.default_rng([seed, int(index)])
    draw = spec.get("draw", {})
    scene = copy.deepcopy(dict(spec.get("scene", {})))
    draws: Dict[str, Any] = {}
    parts = draw.get("parts")
    if parts:
        part = parts[int(rng.integers(len(parts)))]
        mesh: Dict[str, Any] = dict(part) if isinstance(part, Mapping) else {"part": str(part)}
        for key, default in (("translate_mm", [[0, 0]] * 3), ("rotate_deg", [[0, 0]] * 3)):
            ranges = draw.get(key, default)
            if len(ranges) != 3:
                raise ValueError(f"spec [draw] {key}: expected 3 ranges (x, y, z), got {ranges!r}")
            mesh[key] = [_uniform(rng, r, f"{key}[{k}]") for k, r in enumerate(ranges)]
        if "albedo" in draw:
            mesh["albedo"] = _uniform(rng, draw["albedo"], "albedo")
        scene["mesh"] = list(scene.get("mesh", [])) + [mesh]
        draws["mesh"] = mesh
    sensor = dict(scene.get("sensor", {}))
    for key in ("read_noise_e", "full_well_e"):
        if key in draw:
            sensor[key] = _uniform(rng, draw[key], key)
            draws[key] = sensor[key]
    if sensor:
        scene["sensor"] = sensor
    if draw.get("patterns"):
        choice = draw["patterns"][int(rng.integers(len(draw["patterns"])))]
        scene["patterns"] = dict(choice)
        draws["patterns"] = scene["patterns"]
    scene["seed"] = int(rng.integers(2**63 - 1))
    draws["seed"] = scene["seed"]
    return {"scene": scene, "draws": draws}


def scan_name(index: int) -> str:
    """The directory name of scan ``index``."""
    return f"scan_{index:06d}"


def synth_scan(spec: Mapping[str, Any], index: int, out: PathLike, device: Optional[str] = None) -> Dict[str, Any]:
    """Synthesizes scan ``index`` of ``spec`` into ``out/scan_NNNNNN`` (skipped when it
    exists): staged under a hidden name, then renamed into place.

    Returns:
        ``{"index", "path", "skipped", "seconds", "pid"}``.
    """
    import gcls

    t0 = time.perf_counter()
    out = Path(out)
    final = out / scan_name(index)
    result = {"index": index, "path": str(final), "skipped": True, "seconds": 0.0, "pid": os.getpid()}
    if final.is_dir():
        return result
    drawn = draw_scene(spec, index)
    attempt = f".{scan_name(index)}.{uuid.uuid4().hex}"
    stage = out / f"{attempt}.stage"
    # Which process runs this attempt (for an operator, and for the test that kills one).
    note = out / f"{attempt}.pid"
    note.write_text(str(os.getpid()))
    try:
        synth = gcls.synth(drawn["scene"], device=device or spec.get("device", "auto"), out=stage, base=spec.get("_base"))
        record = {
            "format": "gcls-dataset-scan",
            "version": 1,
            "index": index,
            "spec_seed": int(spec.get("seed", 1)),
            "draws": drawn["draws"],
            "scene": drawn["scene"],
            "device": synth.device,
            "frames": int(synth.frames.shape[0]),
            "camera": [int(synth.frames.shape[2]), int(synth.frames.shape[1])],
        }
        (stage / SCAN_RECORD).write_text(json.dumps(record, indent=1))
        try:
            os.rename(stage, final)
        except OSError:
            if not final.is_dir():
                raise
            # Another attempt of this scan finished first: keep its copy.
            return result
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
        note.unlink(missing_ok=True)
    result.update(skipped=False, seconds=time.perf_counter() - t0)
    return result


def decode_out(stack: PathLike, out_name: str = "decoded") -> Path:
    """Where :func:`decode_one` writes the decode of ``stack``: ``PARENT/out_name/NAME`` for
    the stack directory ``PARENT/NAME`` (beside the stack, never inside it: gcls never writes
    into an input)."""
    stack = Path(stack)
    return stack.parent / out_name / stack.name


def decode_one(stack: PathLike, out_name: str = "decoded", device: str = "auto", thresholds: Optional[Mapping[str, Any]] = None) -> Dict[str, Any]:
    """Decodes one stack directory into :func:`decode_out` (skipped when it exists; written
    atomically by the library). Returns ``{"path", "skipped", "summary"}``."""
    import gcls
    from . import _gcls

    out = decode_out(stack, out_name)
    if (out / "summary.json").is_file():
        summary = json.loads(_gcls.read_text(os.fspath(out / "summary.json"), "the decode summary"))
        return {"path": str(out), "skipped": True, "summary": summary}
    r = gcls.decode_stack(stack, device=device, out=out, **dict(thresholds or {}))
    return {"path": str(out), "skipped": False, "summary": r.summary}


def _clean_stages(out: Path) -> None:
    """Removes what killed attempts left behind: staged scans, their pid notes and the
    library's partial directories (only between batches: a running batch owns them)."""
    if not out.is_dir():
        return
    for p in out.iterdir():
        if p.name.startswith(".") and p.name.endswith((".stage", ".partial")):
            shutil.rmtree(p, ignore_errors=True)
        elif p.name.startswith(".scan_") and p.name.endswith(".pid"):
            p.unlink(missing_ok=True)


class _Progress:
    def __init__(self, what: str, total: int, enabled: bool):
        self.what, self.total, self.enabled = what, total, enabled
        self.done = self.skipped = 0
        self.t0 = time.perf_counter()

    def step(self, skipped: bool) -> None:
        self.done += 1
        self.skipped += int(skipped)
        if self.enabled:
            rate = (self.done - self.skipped) / max(time.perf_counter() - self.t0, 1e-9)
            print(
                f"\r{self.what}: {self.done}/{self.total} ({self.skipped} skipped), {rate:.2f}/s",
                end="" if self.done < self.total else "\n",
                file=sys.stderr,
                flush=True,
            )


@dataclass
class BatchReport:
    """What a batch did.

    Attributes:
        results: one dict per item, in input order (see :func:`synth_scan`, :func:`decode_one`).
        seconds: wall-clock time of the whole batch (s).
        made: items made by this run (not skipped).
        per_second: items made per second of the batch.
    """

    results: List[Dict[str, Any]]
    seconds: float
    made: int = 0
    per_second: float = 0.0
    workers: Optional[int] = field(default=None)


def _ray():
    try:
        import ray
    except ModuleNotFoundError as e:
        raise ModuleNotFoundError("gcls.batch needs Ray: pip install 'gcls[ray]' (or serial=True)") from e
    return ray


def _check_reachable(address: Optional[str], timeout_s: float = 10.0) -> None:
    """Fails fast, naming the address, when a `host:port` (or `ray://host:port`) cluster address
    does not accept connections: `ray.init` would otherwise retry for minutes."""
    if not address or address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return
    import socket

    try:
        with socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=timeout_s):
            pass
    except OSError as e:
        raise ConnectionError(f"cannot connect to the Ray cluster at {address}: {e}") from e


def _ensure_ray(address: Optional[str]):
    ray = _ray()
    if not ray.is_initialized():
        _check_reachable(address)
        try:
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        except Exception as e:
            if address is None:
                raise
            # Ray's own messages do not always say which cluster it tried.
            raise ConnectionError(f"cannot connect to the Ray cluster at {address}: {e}") from e
    return ray


def _run(fn, args_list: Sequence[tuple], what: str, *, address: Optional[str], serial: bool, retries: int, gpus_per_task: float, progress: bool) -> BatchReport:
    t0 = time.perf_counter()
    bar = _Progress(what, len(args_list), progress)
    results: List[Optional[Dict[str, Any]]] = [None] * len(args_list)
    workers = None
    if serial:
        for i, args in enumerate(args_list):
            results[i] = fn(*args)
            bar.step(results[i]["skipped"])
    else:
        ray = _ensure_ray(address)
        resources = ray.cluster_resources()
        workers = int(resources.get("CPU", 0))
        num_gpus = gpus_per_task if resources.get("GPU", 0) > 0 else 0
        task = ray.remote(fn).options(
            num_gpus=num_gpus,
            num_cpus=1,
            max_retries=retries,
            retry_exceptions=[OSError, RuntimeError],
        )
        pending = {task.remote(*args): i for i, args in enumerate(args_list)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                results[i] = ray.get(ref)
                bar.step(results[i]["skipped"])
    seconds = time.perf_counter() - t0
    made = sum(1 for r in results if r and not r["skipped"])
    return BatchReport(results=[r for r in results if r is not None], seconds=seconds, made=made, per_second=made / max(seconds, 1e-9), workers=workers)


def synth_dataset(
    spec: Union[PathLike, Mapping[str, Any]],
    n: Optional[int],
    out: PathLike,
    *,
    address: Optional[str] = None,
    serial: bool = False,
    device: Optional[str] = None,
    retries: int = 3,
    gpus_per_task: float = 1.0,
    progress: bool = True,
) -> BatchReport:
    """Generates ``n`` randomized scans of ``spec`` into ``out/scan_000000 ...``.

    Each scan is one Ray task (``num_gpus=gpus_per_task`` where the cluster has GPUs), retried
    up to ``retries`` times when its worker dies or it raises ``OSError``/``RuntimeError``.
    Scans that exist are skipped, so a rerun completes an interrupted dataset.

    Args:
        spec: the spec file (TOML) or dict (see the module docs).
        n: number of scans (default: the spec's ``count``).
        out: the dataset directory.
        address: Ray cluster address (``"auto"``, ``"ray://head:10001"``); default: the
            running Ray, else a local one. Ignored with ``serial``.
        serial: run in this process, one scan after the other, without Ray.
        device: override the spec's device ("auto", "gpu", "cpu").
        retries: retries per task.
        gpus_per_task: GPUs each task requests where the cluster has GPUs.
        progress: print progress to stderr.
    """
    spec = load_spec(spec)
    if n is None:
        n = int(spec.get("count", 0))
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _clean_stages(out)
    todo = [(spec, i, str(out), device) for i in range(n)]
    report = _run(synth_scan, todo, "gcls dataset", address=address, serial=serial, retries=retries, gpus_per_task=gpus_per_task, progress=progress)
    _clean_stages(out)
    return report


def decode_many(
    dirs: Sequence[PathLike],
    *,
    out_name: str = "decoded",
    address: Optional[str] = None,
    serial: bool = False,
    device: str = "auto",
    retries: int = 3,
    gpus_per_task: float = 1.0,
    progress: bool = True,
    **thresholds: Optional[float],
) -> BatchReport:
    """Decodes many stack directories, one Ray task each, into ``PARENT/out_name/NAME`` for
    each ``PARENT/NAME`` (:func:`decode_out`: the CLI's decode outputs, written atomically,
    beside the stacks); directories already decoded are skipped.

    Args:
        dirs: stack directories.
        out_name: the directory beside the stacks that holds their decodes.
        address, serial, retries, gpus_per_task, progress: as for :func:`synth_dataset`.
        device: "auto", "gpu" or "cpu".
        **thresholds: as for :func:`gcls.decode`.
    """
    todo = [(str(d), out_name, device, thresholds) for d in dirs]
    return _run(decode_one, todo, "gcls decode_many", address=address, serial=serial, retries=retries, gpus_per_task=gpus_per_task, progress=progress)
