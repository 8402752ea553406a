"""PoCL on CPUs newer than its LLVM: name the host CPU for it, so "PoCL always works".

pyopencl's wheels bundle PoCL 3.0 built on LLVM 14. LLVM 14 does not know CPUs released
after it (AMD Zen 5, family 1Ah, among them): it names the host ``generic``, PoCL passes that
to Clang as ``-target-cpu``, and every program build fails with "unknown target CPU
'generic'" (pocl/pocl#1049). PoCL 3.0 has no setting that overrides the name.

So, once per machine and PoCL build, a child process builds a one-line kernel on the PoCL
CPU device. If that fails with this error, a copy of the bundled ``libpocl`` is written to
the user cache with its CPU-name function made to return an x86-64 psABI level the host
has (``x86-64-v4`` with AVX-512, else ``x86-64-v3``, else ``x86-64-v2``), and the ICD
loader is pointed at it (``OCL_ICD_VENDORS``: every other vendor file is kept, so GPUs
stay visible). The copy's kernels are built for that level, not tuned for the host.

Nothing is done when the probe passes, when the user has set ``OCL_ICD_FILENAMES``, or
when ``HAIROCL_POCL_CPU=off``; ``HAIROCL_POCL_CPU=<llvm cpu>`` names the CPU by hand.
It must run before the process first asks OpenCL for its platforms (hairocl.device
does so). docs/DECISIONS.md, 'PoCL on new CPUs'.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ERROR = "unknown target CPU"
ENV = "HAIROCL_POCL_CPU"
_done = False                  # prepare() has run in this process
_used: str | None = None       # the CPU name it gave PoCL, if it did

# pocl_get_llvm_cpu_name of the bundled build: call getHostCPUName; if it returned an
# empty name, fall back to a 7-byte literal. The patch empties the name and points the
# fallback (malloc size, length, string) at a name that LLVM 14 knows.
_CALL = re.compile(rb"\x55\x53\x48\x83\xec\x08(\xe8....)\x48\x85\xd2\x74.\x48\x89\xc5"
                   rb"\x48\x89\xd3\x48\x8d\x7a\x01\xe8", re.S)
_FALLBACK = re.compile(rb"\xbf\x08\x00\x00\x00\xbb\x07\x00\x00\x00\x48\x8d\x2d(....)", re.S)

_PROBE = r"""
import sys, pyopencl as cl
devs = [d for p in cl.get_platforms() if "portable computing language" in p.name.lower()
        for d in p.get_devices() if d.type & cl.device_type.CPU]
if not devs:
    sys.exit(0)
ctx = cl.Context(devs[:1])
try:
    cl.Program(ctx, "__kernel void k(__global float* a) { a[0] = 1.0f; }").build()
except cl.Error as e:
    print(str(e)); sys.exit(3)
"""


def _cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hairocl" / "pocl-cpu"


def _bundled_pocl() -> Path | None:
    """The libpocl that pyopencl's wheel ships, if it ships one."""
    import importlib.util
    spec = importlib.util.find_spec("pyopencl")
    if spec is None or spec.origin is None:
        return None
    libs = Path(spec.origin).parent / ".libs"
    found = sorted(libs.glob("libpocl*.so*"))
    return found[0] if found else None


def host_level(flags: set[str]) -> str:
    """The highest x86-64 psABI level whose features the host's /proc/cpuinfo flags list."""
    v2 = {"cx16", "lahf_lm", "popcnt", "sse4_1", "sse4_2", "ssse3"}
    v3 = v2 | {"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"}
    v4 = v3 | {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"}
    for name, need in (("x86-64-v4", v4), ("x86-64-v3", v3), ("x86-64-v2", v2)):
        if need <= flags:
            return name
    return "x86-64-v2"


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    m = re.search(r"^flags\s*:\s*(.*)$", text, re.M)
    return set(m.group(1).split()) if m else set()


def patched(lib: bytes, cpu: str) -> bytes:
    """lib with pocl_get_llvm_cpu_name made to return cpu; ValueError where the code or
    the name is not found exactly once."""
    calls, falls = list(_CALL.finditer(lib)), list(_FALLBACK.finditer(lib))
    names = [m.start() + 1 for m in re.finditer(b"\x00" + re.escape(cpu.encode()) + b"\x00",
                                                lib)]
    if len(calls) != 1 or not names:
        raise ValueError(f"PoCL's CPU-name code ({len(calls)} matches) or the name '{cpu}' "
                         f"({len(names)}) not found")
    call = calls[0]
    falls = [f for f in falls if 0 < f.start() - call.start() < 128]
    if len(falls) != 1:
        raise ValueError("PoCL's CPU-name fallback not found")
    f = falls[0].start()
    old = f + 17 + int.from_bytes(lib[f + 13:f + 17], "little", signed=True)
    if lib[old:old + 8] != b"generic\x00":
        raise ValueError("PoCL's CPU-name fallback does not read 'generic'")
    out = bytearray(lib)
    at = call.start(1)
    out[at:at + 5] = b"\x31\xd2\x90\x90\x90"           # xor edx, edx: an empty name
    n = len(cpu)
    out[f + 1:f + 5] = (n + 1).to_bytes(4, "little")    # malloc(n + 1)
    out[f + 6:f + 10] = n.to_bytes(4, "little")         # length n
    disp = names[0] - (f + 17)                          # lea rbp, [rip + disp]
    out[f + 13:f + 17] = disp.to_bytes(4, "little", signed=True)
    return bytes(out)


def _probe(env: dict[str, str]) -> str:
    """'' where a kernel builds on PoCL's CPU device in a child process, else its error."""
    r = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                       text=True, timeout=300)
    return "" if r.returncode == 0 else (r.stdout + r.stderr)


def _vendor_dir(root: Path, copy: Path) -> Path:
    """root's vendors folder for the vendor files the loader would read now: every .icd
    but PoCL's, and the copy's. One folder per set of files, so a driver installed after
    the copy was written is listed."""
    src = Path(os.environ.get("OCL_ICD_VENDORS") or "/etc/OpenCL/vendors")
    icds = {}
    if src.is_dir():
        for icd in sorted(src.glob("*.icd")):
            text = icd.read_text(errors="replace")
            if "pocl" not in text.lower():
                icds[icd.name] = text
    icds["pocl-hairocl.icd"] = f"{copy}\n"
    tag = hashlib.sha256(repr(sorted(icds.items())).encode()).hexdigest()[:12]
    vend = root / f"vendors-{tag}"
    if not vend.exists():
        def fill(tmp: Path) -> None:
            for name, text in icds.items():
                (tmp / name).write_text(text)
        _publish(vend, fill)
    return vend


def prepare() -> str | None:
    """Point the ICD loader at a CPU-named PoCL where the bundled one cannot build on this
    host, and return the CPU name used; None (and nothing done) elsewhere. Only the
    first call in a process acts."""
    global _done
    if _done:
        return _used
    _done = True
    try:
        return _prepare()
    except (OSError, ValueError, subprocess.SubprocessError) as exc:
        print(f"hairocl: left PoCL as installed ({type(exc).__name__}: {exc}); "
              f"{ENV}=off silences this", file=sys.stderr)
        return None


def _prepare() -> str | None:
    global _used
    choice = os.environ.get(ENV, "").strip()
    if choice.lower() == "off" or os.environ.get("OCL_ICD_FILENAMES"):
        return None
    vendors = os.environ.get("OCL_ICD_VENDORS", "")
    if vendors.startswith(str(_cache_root())):       # set by a parent process
        mark = Path(vendors).parent / "patched"
        if mark.exists():
            _used = mark.read_text().strip()
        return _used
    lib = _bundled_pocl()
    if lib is None or not sys.platform.startswith("linux"):
        return None
    st = lib.stat()
    cpu = choice or host_level(_cpu_flags())
    key = hashlib.sha256(f"{lib}|{st.st_size}|{st.st_mtime_ns}|{cpu}".encode()).hexdigest()[:16]
    root = _cache_root() / key
    if (root / "ok").exists():
        return None
    if not (root / "patched").exists():
        err = "" if choice else _probe(dict(os.environ))
        if ERROR not in err:
            _publish(root, lambda tmp: (tmp / "ok").write_text("the bundled PoCL builds\n"))
            return None
        _publish(root, lambda tmp: _write_copy(tmp, lib, cpu))
        print(f"hairocl: PoCL's LLVM does not know this CPU; wrote a copy that builds for "
              f"{cpu} ({root}; docs/DECISIONS.md, 'PoCL on new CPUs')", file=sys.stderr)
    _used = cpu
    os.environ["OCL_ICD_VENDORS"] = str(_vendor_dir(root, _copy_path(root, lib)))
    return cpu


def _copy_path(root: Path, lib: Path) -> Path:
    """Where root holds the patched copy of lib: as in the wheel, under pyopencl/.libs."""
    return root / "pyopencl" / ".libs" / lib.name


def _publish(root: Path, fill) -> None:
    """Fill a private folder and rename it to root, so that processes racing to the same
    cache (test workers, Ray workers) never see a half-written one."""
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = root.parent / f".{root.name}.{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    fill(tmp)
    try:
        tmp.rename(root)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)   # another process published it first


def _write_copy(tmp: Path, lib: Path, cpu: str) -> None:
    """The patched library laid out as in the wheel (PoCL finds its kernel library at
    ../../pocl_binary_distribution from its own folder) and a mark naming the CPU."""
    out = _copy_path(tmp, lib)
    out.parent.mkdir(parents=True)
    (tmp / "pocl_binary_distribution").symlink_to(
        lib.parent.parent.parent / "pocl_binary_distribution", target_is_directory=True)
    out.write_bytes(patched(lib.read_bytes(), cpu))
    out.chmod(0o755)
    (tmp / "patched").write_text(f"{cpu}\n")
