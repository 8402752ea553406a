"""hairocl.pocl_cpu: the CPU name given to a PoCL whose LLVM does not know the host."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hairocl import pocl_cpu

V3 = {"cx16", "lahf_lm", "popcnt", "sse4_1", "sse4_2", "ssse3", "avx", "avx2", "bmi1",
      "bmi2", "f16c", "fma", "abm", "movbe", "xsave"}
V4 = V3 | {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"}


def test_host_level_is_the_highest_level_whose_features_all_show():
    assert pocl_cpu.host_level(V4 | {"sha_ni"}) == "x86-64-v4"
    assert pocl_cpu.host_level(V4 - {"avx512vl"}) == "x86-64-v3"
    assert pocl_cpu.host_level(V3 - {"fma"}) == "x86-64-v2"
    assert pocl_cpu.host_level(set()) == "x86-64-v2"


def _fake_lib(gap: int = 0x4000) -> tuple[bytes, int, int]:
    """Bytes laid out like the bundled libpocl around pocl_get_llvm_cpu_name: the
    function, then rodata with 'generic' and an LLVM CPU table entry. Returns the bytes,
    the function's offset and the offset of the name 'x86-64-v3'."""
    func_at = 0x1000
    body = (b"\x55\x53\x48\x83\xec\x08" + b"\xe8\x05\x8a\xb0\x03"    # call getHostCPUName
            + b"\x48\x85\xd2\x74\x30\x48\x89\xc5\x48\x89\xd3\x48\x8d\x7a\x01"
            + b"\xe8\x41\xb1\xec\xff" + b"\x90" * 27)
    fall_at = func_at + len(body)
    generic_at = func_at + gap
    lea_end = fall_at + 17
    fallback = (b"\xbf\x08\x00\x00\x00\xbb\x07\x00\x00\x00\x48\x8d\x2d"
                + (generic_at - lea_end).to_bytes(4, "little", signed=True) + b"\xeb\xc7")
    lib = bytearray(0x8000)
    lib[func_at:func_at + len(body)] = body
    lib[fall_at:fall_at + len(fallback)] = fallback
    lib[generic_at - 1:generic_at + 8] = b"\x00generic\x00"
    name_at = generic_at + 0x100
    lib[name_at - 1:name_at + 10] = b"\x00x86-64-v3\x00"
    return bytes(lib), func_at, name_at


def test_patch_empties_the_host_name_and_points_the_fallback_at_the_level():
    lib, func, name_at = _fake_lib()
    out = pocl_cpu.patched(lib, "x86-64-v3")
    assert len(out) == len(lib)
    assert out[func + 6:func + 11] == b"\x31\xd2\x90\x90\x90"      # xor edx, edx
    f = out.index(b"\xbf", func + 11)
    assert int.from_bytes(out[f + 1:f + 5], "little") == len("x86-64-v3") + 1
    assert int.from_bytes(out[f + 6:f + 10], "little") == len("x86-64-v3")
    target = f + 17 + int.from_bytes(out[f + 13:f + 17], "little", signed=True)
    assert target == name_at and out[target:target + 9] == b"x86-64-v3"
    changed = [i for i in range(len(lib)) if lib[i] != out[i]]
    assert changed and min(changed) >= func and max(changed) < f + 17


def test_patch_refuses_code_or_names_it_does_not_know():
    lib, func, _ = _fake_lib()
    with pytest.raises(ValueError, match="znver9"):
        pocl_cpu.patched(lib, "znver9")
    broken = bytearray(lib)
    broken[func + 11] ^= 0xFF
    with pytest.raises(ValueError, match="CPU-name code"):
        pocl_cpu.patched(bytes(broken), "x86-64-v3")
    twice = lib + lib
    with pytest.raises(ValueError):
        pocl_cpu.patched(twice, "x86-64-v3")


def test_the_bundled_pocl_is_patchable():
    """pyopencl's own libpocl, where it is the LLVM 14 build, holds the code the patch
    expects, once, for every level: a rebuild that moves it fails here, not on a user's
    new CPU. A PoCL on a newer LLVM may not need the patch, and is not asked to take it."""
    lib = pocl_cpu._bundled_pocl()
    if lib is None:
        pytest.skip("this pyopencl bundles no PoCL")
    data = lib.read_bytes()
    if b"LLVM 14." not in data:
        pytest.skip("the bundled PoCL is not the LLVM 14 build")
    for level in ("x86-64-v2", "x86-64-v3", "x86-64-v4"):
        assert len(pocl_cpu.patched(data, level)) == len(data)


def test_a_child_process_builds_on_pocl_with_the_environment_it_inherits(tmp_path):
    """Whatever this host needs (a patched copy or none), a process started from here
    builds a kernel on PoCL's CPU device through hairocl.device."""
    code = ("import hairocl.device as d, numpy as np; rt = d.get_runtime('portable'); "
            "print(d.probe(rt))")
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert float(r.stdout.split()[-1]) < 1e-5


def test_an_unwritable_cache_leaves_pocl_as_installed(tmp_path, monkeypatch, capsys):
    """A cache it cannot write is said once and changes nothing: the device layer goes on
    with PoCL as installed instead of failing every run."""
    blocker = tmp_path / "cache"
    blocker.write_text("a file where the cache folder would go")
    monkeypatch.setattr(pocl_cpu, "_cache_root", lambda: blocker / "hairocl" / "pocl-cpu")
    monkeypatch.setattr(pocl_cpu, "_done", False)
    monkeypatch.setattr(pocl_cpu, "_probe", lambda env: "error: unknown target CPU 'generic'")
    monkeypatch.delenv("OCL_ICD_VENDORS", raising=False)
    monkeypatch.delenv(pocl_cpu.ENV, raising=False)
    if pocl_cpu._bundled_pocl() is None:
        pytest.skip("this pyopencl bundles no PoCL")
    assert pocl_cpu.prepare() is None
    assert "left PoCL as installed" in capsys.readouterr().err
    assert "OCL_ICD_VENDORS" not in os.environ


def test_the_vendor_folder_follows_the_drivers_installed_now(tmp_path, monkeypatch):
    """Every vendor file but PoCL's is kept beside the copy, and a driver installed after
    the copy was written gets a folder that lists it."""
    src = tmp_path / "vendors"
    src.mkdir()
    (src / "pocl.icd").write_text("libpocl.so.2\n")
    (src / "nvidia.icd").write_text("libnvidia-opencl.so.1\n")
    monkeypatch.setenv("OCL_ICD_VENDORS", str(src))
    root = tmp_path / "root"
    copy = root / "pyopencl" / ".libs" / "libpocl-x.so"
    first = pocl_cpu._vendor_dir(root, copy)
    assert sorted(p.name for p in first.iterdir()) == ["nvidia.icd", "pocl-hairocl.icd"]
    assert (first / "pocl-hairocl.icd").read_text() == f"{copy}\n"
    assert pocl_cpu._vendor_dir(root, copy) == first
    (src / "intel.icd").write_text("libintelocl.so\n")
    second = pocl_cpu._vendor_dir(root, copy)
    assert second != first and (second / "intel.icd").exists()
