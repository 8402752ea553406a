"""The OpenCL device layer: device choice, contexts, program build and cache, memory checks.

Choice order (never interactive): an explicit ``device`` argument or ``--device``
option, else ``PYOPENCL_CTX``, else the first GPU, else PoCL's CPU device, else any
device. Programs are built once per (context, joined source, build options); the
joined source is ``common.h`` followed by the stage's ``.cl`` file, so the key covers
both. A failed build raises :class:`KernelBuildError` and nothing else.
"""

from __future__ import annotations

import hashlib
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np
import pyopencl as cl

from . import pocl_cpu

HEADER = "common.h"
BUILD_STD = "-cl-std=CL1.2"


class KernelBuildError(RuntimeError):
    """An OpenCL program failed to build; the message carries log and numbered source."""


class DeviceMemoryError(MemoryError):
    """A request for more device memory than the device can give."""


class DeviceNotFoundError(LookupError):
    """No OpenCL device matches the requested choice."""


def kernel_dir() -> Path:
    """Where the ``.cl`` sources are: the source tree, else the installed package."""
    env = os.environ.get("HAIROCL_KERNELS")
    candidates = [Path(env)] if env else []
    here = Path(__file__).resolve().parent
    candidates += [here.parent / "kernels", here / "kernels"]
    for c in candidates:
        if (c / HEADER).is_file():
            return c
    raise FileNotFoundError(
        f"hairocl kernels not found (looked in {', '.join(map(str, candidates))})")


def stage_source(stage: str) -> str:
    """The header and the stage's source joined, with #line marks for the compiler."""
    kdir = kernel_dir()
    path = kdir / f"{stage}.cl"
    if not path.is_file():
        raise FileNotFoundError(f"no kernel source for stage '{stage}': {path}")
    header = (kdir / HEADER).read_text()
    body = path.read_text()
    return f'#line 1 "{HEADER}"\n{header}\n#line 1 "{stage}.cl"\n{body}'


def _numbered(source: str) -> str:
    """Number the lines of each joined file as the compiler's #line marks do."""
    out, name, n = [], "?", 0
    for line in source.splitlines():
        if line.startswith("#line "):
            parts = line.split()
            n = int(parts[1]) - 1
            name = parts[2].strip('"') if len(parts) > 2 else name
            continue
        n += 1
        out.append(f"{name}:{n:4d}| {line}")
    return "\n".join(out)


def build_options(defines: Mapping[str, object] | None = None) -> list[str]:
    """Build options in a fixed order: the language standard, then sorted -D defines."""
    opts = [BUILD_STD]
    for k in sorted(defines or {}):
        v = (defines or {})[k]
        if isinstance(v, bool):
            v = int(v)
        if isinstance(v, float):
            v = repr(float(v)) + "f"
        opts.append(f"-D{k}={v}")
    return opts


@dataclass(frozen=True)
class DeviceInfo:
    """One row of ``hairocl devices``."""

    index: int
    platform: str
    name: str
    kind: str
    global_mem: int
    max_alloc: int
    compute_units: int
    max_clock_mhz: int
    version: str

    def describe(self) -> str:
        return (f"[{self.index}] {self.name} ({self.kind}) on {self.platform}: "
                f"{self.global_mem / 2**30:.1f} GiB, {self.compute_units} compute units, "
                f"{self.max_clock_mhz} MHz, {self.version}")


def _platforms() -> list[cl.Platform]:
    """OpenCL's platforms, each once: a loader that reads one library from two vendor
    files (hairocl.pocl_cpu's copy beside pyopencl's own) lists its platform twice."""
    pocl_cpu.prepare()
    seen: set[int] = set()
    out = []
    for p in cl.get_platforms():
        if p.int_ptr not in seen:
            seen.add(p.int_ptr)
            out.append(p)
    return out


def _all_devices() -> list[cl.Device]:
    devices: list[cl.Device] = []
    try:
        platforms = _platforms()
    except cl.Error:
        return devices
    for p in platforms:
        try:
            devices.extend(p.get_devices())
        except cl.Error:
            continue
    return devices


def _kind(d: cl.Device) -> str:
    t = d.type
    if t & cl.device_type.GPU:
        return "GPU"
    if t & cl.device_type.CPU:
        return "CPU"
    if t & cl.device_type.ACCELERATOR:
        return "accelerator"
    return "other"


def list_devices() -> list[DeviceInfo]:
    """Every OpenCL device of every platform, in one flat, stable index order."""
    rows = []
    for i, d in enumerate(_all_devices()):
        rows.append(DeviceInfo(i, d.platform.name.strip(), d.name.strip(), _kind(d),
                               int(d.global_mem_size), int(d.max_mem_alloc_size),
                               int(d.max_compute_units), int(d.max_clock_frequency),
                               d.version.strip()))
    return rows


def _match(devices: list[cl.Device], choice: str, what: str) -> cl.Device:
    choice = choice.strip()
    if choice.isdigit():
        i = int(choice)
        if i < len(devices):
            return devices[i]
        raise DeviceNotFoundError(f"{what} index {i} is out of range ({len(devices)} devices)")
    low = choice.lower()
    for d in devices:
        if low in d.name.lower() or low in d.platform.name.lower():
            return d
    names = ", ".join(f"'{d.name.strip()}'" for d in devices) or "none"
    raise DeviceNotFoundError(f"{what} '{choice}' matches no OpenCL device (have: {names})")


def _from_pyopencl_ctx(value: str) -> cl.Device:
    """PYOPENCL_CTX as pyopencl reads it: 'platform[:device]', each an index or a substring."""
    plat_s, _, dev_s = value.partition(":")
    platforms = _platforms()
    if plat_s.strip() == "":
        plat = platforms[0]
    elif plat_s.strip().isdigit():
        plat = platforms[int(plat_s)]
    else:
        matches = [p for p in platforms if plat_s.lower() in p.name.lower()]
        if not matches:
            raise DeviceNotFoundError(f"PYOPENCL_CTX='{value}': no platform matches '{plat_s}'")
        plat = matches[0]
    devs = plat.get_devices()
    return _match(devs, dev_s or "0", f"PYOPENCL_CTX='{value}' device")


def choose_device(device: str | int | cl.Device | None = None) -> cl.Device:
    """Pick one OpenCL device by the project's order (see module docstring)."""
    if isinstance(device, cl.Device):
        return device
    devices = _all_devices()
    if not devices:
        raise DeviceNotFoundError(
            "no OpenCL device found: install PoCL (pip install 'pyopencl[pocl]') "
            "or a vendor OpenCL driver")
    if device is not None and str(device).strip() != "":
        return _match(devices, str(device), "device")
    env = os.environ.get("PYOPENCL_CTX")
    if env:
        return _from_pyopencl_ctx(env)
    gpus = [d for d in devices if d.type & cl.device_type.GPU]
    if gpus:
        return gpus[0]
    pocl = [d for d in devices if "portable computing language" in d.platform.name.lower()
            or "pocl" in d.platform.name.lower()]
    cpus = [d for d in pocl if d.type & cl.device_type.CPU]
    return (cpus or pocl or devices)[0]


@dataclass
class Runtime:
    """One device's context and queue, with its program and kernel caches."""

    device: cl.Device
    context: cl.Context
    queue: cl.CommandQueue
    _programs: dict = field(default_factory=dict, repr=False)
    _kernels: dict = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def name(self) -> str:
        return f"{self.device.name.strip()} ({self.device.platform.name.strip()})"

    @property
    def is_cpu(self) -> bool:
        return bool(self.device.type & cl.device_type.CPU)

    def program(self, stage: str, defines: Mapping[str, object] | None = None) -> cl.Program:
        """The stage's program built with these defines, from the cache when it is there."""
        source = stage_source(stage)
        opts = build_options(defines)
        key = (hashlib.sha256(source.encode()).hexdigest(), tuple(opts))
        with self._lock:
            prg = self._programs.get(key)
            if prg is None:
                prg = _build(self.context, self.device, stage, source, opts)
                self._programs[key] = prg
            return prg

    def kernel(self, stage: str, name: str,
               defines: Mapping[str, object] | None = None) -> cl.Kernel:
        """One kernel handle per (program, name), fetched once."""
        prg = self.program(stage, defines)
        key = (id(prg), name)
        with self._lock:
            k = self._kernels.get(key)
            if k is None:
                k = cl.Kernel(prg, name)
                self._kernels[key] = k
            return k

    def check_alloc(self, nbytes: int, what: str, total: int | None = None) -> None:
        """Refuse a buffer (or a set of buffers totalling ``total``) the device cannot hold."""
        max_alloc = int(self.device.max_mem_alloc_size)
        global_mem = int(self.device.global_mem_size)
        total = nbytes if total is None else total
        if nbytes > max_alloc or total > global_mem:
            raise DeviceMemoryError(
                f"{what} needs {nbytes / 2**20:.1f} MiB in one buffer "
                f"({total / 2**20:.1f} MiB in all), but {self.device.name.strip()} allows "
                f"{max_alloc / 2**20:.1f} MiB per buffer and {global_mem / 2**20:.1f} MiB in all")

    def fit_count(self, bytes_per_item: int, fixed_bytes: int = 0,
                  fraction: float = 0.5) -> int:
        """How many items of this size fit in a share of the device's memory."""
        budget = min(int(self.device.global_mem_size * fraction) - fixed_bytes,
                     int(self.device.max_mem_alloc_size))
        return max(0, budget // max(1, bytes_per_item))

    def to_device(self, array: np.ndarray, what: str = "buffer") -> cl.Buffer:
        """A read-only device copy of a host array (checked against device memory)."""
        a = np.ascontiguousarray(array)
        self.check_alloc(a.nbytes, what)
        mf = cl.mem_flags
        return cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)

    def empty(self, nbytes: int, what: str = "buffer") -> cl.Buffer:
        """An uninitialised read-write device buffer of at least one byte."""
        self.check_alloc(nbytes, what)
        return cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size=max(1, int(nbytes)))


def _build(ctx: cl.Context, dev: cl.Device, stage: str, source: str,
           opts: list[str]) -> cl.Program:
    prg = cl.Program(ctx, source)
    try:
        return prg.build(options=opts, devices=[dev])
    except cl.Error as exc:
        try:
            log = prg.get_build_info(dev, cl.program_build_info.LOG)
        except cl.Error:
            log = ""
        log = (log or str(exc)).strip()
        raise KernelBuildError(
            f"OpenCL build of stage '{stage}' failed\n"
            f"  options: {' '.join(opts)}\n"
            f"  device:  {dev.name.strip()} ({dev.platform.name.strip()})\n"
            f"--- build log ---\n{log}\n"
            f"--- source ---\n{_numbered(source)}") from None


_RUNTIMES: dict[int, Runtime] = {}
_RT_LOCK = threading.Lock()


def get_runtime(device: str | int | cl.Device | Runtime | None = None) -> Runtime:
    """The cached runtime (context, queue, programs) of the chosen device."""
    if isinstance(device, Runtime):
        return device
    dev = choose_device(device)
    key = dev.int_ptr
    with _RT_LOCK:
        rt = _RUNTIMES.get(key)
        if rt is None:
            ctx = cl.Context([dev])
            rt = Runtime(dev, ctx, cl.CommandQueue(ctx))
            _RUNTIMES[key] = rt
        return rt


def probe(device: str | int | cl.Device | Runtime | None = None, n: int = 1000,
          seed: int = 0) -> float:
    """Run the probe kernel and return its largest error against NumPy (float64)."""
    rt = get_runtime(device)
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    scale = 1.5
    k = rt.kernel("probe", "probe_rotate", {"PROBE_SCALE": scale})
    out = np.empty_like(xyz)
    d_rot = rt.to_device(q.astype(np.float32), "rotation")
    d_xyz = rt.to_device(xyz, "points")
    d_out = rt.empty(out.nbytes, "output")
    k(rt.queue, (n,), None, d_rot, d_xyz, d_out, np.int32(n))
    cl.enqueue_copy(rt.queue, out, d_out)
    rt.queue.finish()
    ref = (xyz.astype(np.float64) @ q.T) * scale
    return float(np.abs(out - ref).max())
